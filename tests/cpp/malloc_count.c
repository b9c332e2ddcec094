/* An LD_PRELOAD library for tests/test_allocations.py: counts the calls of the malloc family between
 * qpwbc_count_start() and qpwbc_count_stop() (found with ctypes in the preloading process). Every
 * C++ allocation (operator new, Eigen's aligned_malloc) ends in one of them. */
#include <stddef.h>

extern void* __libc_malloc(size_t);
extern void* __libc_calloc(size_t, size_t);
extern void* __libc_realloc(void*, size_t);
extern void* __libc_memalign(size_t, size_t);

static long count = 0;
static int counting = 0;

void qpwbc_count_start(void) { count = 0; counting = 1; }
long qpwbc_count_stop(void) { counting = 0; return count; }

void* malloc(size_t size) { count += counting; return __libc_malloc(size); }
void* calloc(size_t n, size_t size) { count += counting; return __libc_calloc(n, size); }
void* realloc(void* p, size_t size) { count += counting; return __libc_realloc(p, size); }
void* aligned_alloc(size_t alignment, size_t size) { count += counting; return __libc_memalign(alignment, size); }
int posix_memalign(void** p, size_t alignment, size_t size) {
  count += counting;
  *p = __libc_memalign(alignment, size);
  return *p ? 0 : 12; /* ENOMEM */
}
