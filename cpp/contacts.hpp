// Rigid contacts with the world and the contact-consistent controlled system they leave
// (docs/theory.md, section 11).
//
// With the contact Jacobian J_c (nc x nv, each contact's rows LOCAL_WORLD_ALIGNED at its frame:
// force then torque for a surface, force only for a point) and its drift c_c = Jdot_c v, the
// dynamics and the contact are
//
//   A qdd + h = S^T Gamma + J_c^T f,     J_c qdd + c_c = 0,
//
// f the contact forces (force [N], then torque about the frame origin [N m], world axes). The
// contacts must pin independent directions of the base: J_cb (the base block of J_c, nc x 6) of
// full row rank nc <= 6, as one surface or one point contact has (two point contacts do not: the
// rotation about the line through them stays free, and J_cb has rank 5). Then, from the QR
// factorisation J_cb^T = [Q_1 Q_2] [R; 0] (Q_2: 6 x o, o = 6 - nc, a basis of null(J_cb)),
// every consistent acceleration is
//
//   qdd = [Q_2; 0] y + [K; I] x + [k_0; 0],   K = -J_cb^+ J_cr,  k_0 = -J_cb^+ c_c,  J_cb^+ = Q_1 R^-T,
//
// x = qdd_r and y the base directions the contacts leave free. Projecting the dynamics on these
// directions removes f (J_c N = 0) and leaves S N = [0 I]: the y rows are unactuated and are
// eliminated exactly as the free-floating base is (floating_base.hpp), with A' = N^T A N and
// h' = N^T (A qdd_0 + h):
//
//   A_a = A'_xx - A'_xy A'_yy^-1 A'_yx,   h_a = h'_x - A'_xy A'_yy^-1 h'_y,   Gamma = A_a x + h_a,
//   qdd_b = B x + b_0,   B = K - Q_2 A'_yy^-1 A'_yx,   b_0 = k_0 - Q_2 A'_yy^-1 h'_y,
//   J qdd + c = (J_r + J_b B) x + (c + J_b b_0)   for task rows J with drift c,
//
// the contact-consistent inertia, bias and Jacobians. No contact (nc = 0) is the free-floating
// reduction. The contact forces follow from the base rows of the dynamics, which the elimination
// left in range(J_cb^T):  f = R^-1 Q_1^T (A_b qdd + h_b)  (A_b, h_b: the first six rows).
// c_c is the classical drift, so J_c qdd + c_c = d/dt (J_c v): the contact's velocity is held (zero
// for a contact at rest, where this is pinocchio's constrained dynamics exactly).
#pragma once

#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/QR>

#include "controlled_system.hpp"
#include "floating_base.hpp"
#include "joint_limits.hpp"
#include "robot_sample.hpp"
#include "tasks.hpp"

namespace qpwbc {

/// A surface contact holds the frame's whole motion (6 rows: force, torque); a point contact its
/// origin's position (3 rows: force).
enum class ContactKind { surface, point };

/// What a unilateral contact may transmit, in its axes (t_1, t_2, n): the frame's world axes at the
/// state (n its z axis) or, for a point contact given a world `normal`, that normal and tangents
/// completing it. With f = (f_lin, tau) the rows C f <= d are
///
///   n.f_lin >= min_normal;
///   mu finite, the pyramid of `facets` sides inscribed in the cone |f_t| <= mu n.f_lin:
///     (cos a_i t_1 + sin a_i t_2).f_lin <= mu cos(pi / facets) n.f_lin,   a_i = 2 pi i / facets;
///   a surface with a centre-of-pressure rectangle (the CoP p = (-tau.t_2, tau.t_1) / n.f_lin about the
///     frame origin): x_min n.f_lin <= -tau.t_2 <= x_max n.f_lin,  y_min n.f_lin <= tau.t_1 <= y_max n.f_lin;
///   a surface with `yaw` finite: |tau.n| <= yaw n.f_lin.
/// A bilateral contact (a grasp) has none.
struct ContactLimits {
  bool unilateral = false;
  double min_normal = 0.0;                                ///< [N], >= 0
  double mu = std::numeric_limits<double>::infinity();    ///< friction coefficient, >= 0 (inf: none)
  int facets = 4;                                         ///< >= 3
  bool has_normal = false;                                ///< point contacts: `normal` given
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();      ///< world, unit
  bool has_cop = false;
  double cop_x_min = 0.0, cop_x_max = 0.0, cop_y_min = 0.0, cop_y_max = 0.0;  ///< [m], in (t_1, t_2)
  double yaw = std::numeric_limits<double>::infinity();   ///< [m], >= 0 (inf: none)

  /// How many rows C f <= d a contact of `size` rows (6: surface, 3: point) has.
  int rows(int size) const;
};

/// One rigid contact of a frame with the world.
struct Contact {
  std::string name;
  int frame = -1;
  ContactKind kind = ContactKind::surface;
  ContactLimits limits;

  /// Its rows in J_c and f: 6 or 3.
  int size() const { return kind == ContactKind::surface ? 6 : 3; }
};

/// The contacts a controller holds, their rows stacked in order.
class ContactSet {
 public:
  /// Throws std::invalid_argument if a frame id is negative, the contacts have more than six rows,
  /// or a contact's limits are out of range (a negative mu, min_normal or yaw, fewer than 3 facets,
  /// an empty CoP rectangle, a CoP or yaw bound on a point, a normal that is not unit or not on a
  /// point, any limit on a bilateral contact).
  explicit ContactSet(std::vector<Contact> contacts);

  const std::vector<Contact>& contacts() const { return contacts_; }
  /// nc, the rows of J_c and f
  int size() const { return size_; }
  /// The first row of contact i.
  int offset(int i) const { return offsets_[i]; }
  /// The rows C f <= d of every unilateral contact, stacked in order.
  int limit_rows() const { return limit_rows_; }

 private:
  std::vector<Contact> contacts_;
  std::vector<int> offsets_;
  int size_ = 0, limit_rows_ = 0;
};

/// The contact-consistent controlled system (x = qdd_r, Gamma = A_a x + h_a) of the header's
/// comment. Workspaces are sized at construction; update() does not allocate.
class ContactDynamics : public FormedSystem {
 public:
  ContactDynamics(int nv, std::shared_ptr<const ContactSet> contacts);

  /// The reduction at `sample`, whose contact frames must be sampled. Throws std::runtime_error if
  /// J_cb is rank deficient (the contacts do not pin nc independent base directions) or A'_yy or
  /// A_a is not positive definite.
  void update(const RobotSample& sample);

  const ContactSet& contacts() const { return *contacts_; }
  /// f (nc) for the full acceleration qdd (nv): R^-1 Q_1^T (A_b qdd + h_b).
  void contact_force(const ConstVectorRef& acceleration, VectorRef force) const;
  /// f = F x + f_0 over the variables x = qdd_r: F = R^-1 Q_1^T (A_bb B + A_br) (nc x n).
  const MatrixXd& force_map() const { return force_map_; }
  const VectorXd& force_offset() const { return force_offset_; }  ///< f_0 = R^-1 Q_1^T (A_bb b_0 + h_b)
  /// The rows C f <= d (contacts().limit_rows() of them, C: rows x nc) in the contacts' axes at the
  /// last update.
  void limit_rows(Eigen::Ref<RowMatrixXd> C, VectorRef d) const;
  /// One report per unilateral contact for the forces f (nc): a row within 1e-6 (1 + |f_i|) of its
  /// bound is active, one past it by more than that is violated (`violation`: the largest excess [N];
  /// a non-finite force is violated by inf).
  void assess(const ConstVectorRef& force, std::vector<LimitReport>& reports) const;
  const MatrixXd& contact_jacobian() const { return jacobian_; }  ///< J_c (nc x nv)
  const VectorXd& contact_drift() const { return drift_; }        ///< c_c = Jdot_c v (nc)

  int size() const override { return n_; }
  int base_size() const override { return 0; }
  void reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift, Eigen::Ref<RowMatrixXd> reduced_jacobian,
              VectorRef reduced_drift) const override;
  void full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const override;

 private:
  std::shared_ptr<const ContactSet> contacts_;
  int n_, nc_, o_;  // joints, contact rows, free base directions (6 - nc)
  MatrixXd base_inertia_;                // A_b, the first six rows of A (6 x nv), at the last update
  Vector6d base_nonlinear_;              // h_b
  MatrixXd jacobian_;                    // J_c
  VectorXd drift_;                       // c_c
  Eigen::HouseholderQR<MatrixXd> base_qr_;  // of J_cb^T (6 x nc)
  MatrixXd rotation_;                    // [Q_1 Q_2] (6 x 6)
  VectorXd householder_;                 // workspace for Q
  MatrixXd pinned_;                      // K (6 x n), then B
  VectorXd pinned_offset_;               // k_0 (6), then b_0
  MatrixXd base_rows_;                   // A_bb K + A_br (6 x n)
  Vector6d base_bias_;                   // A_bb k_0 + h_b
  MatrixXd pinned_rows_;                 // R^-T J_cr (nc x n)
  VectorXd pinned_drift_;                // R^-T c_c (nc)
  MatrixXd free_base_;                   // A_bb Q_2 (6 x o)
  MatrixXd free_inertia_;                // A'_yy (o x o)
  Eigen::LLT<MatrixXd> free_llt_;
  MatrixXd free_coupling_;               // A'_yx, then A'_yy^-1 A'_yx (o x n)
  VectorXd free_bias_;                   // h'_y, then A'_yy^-1 h'_y (o)
  MatrixXd free_rows_;                   // A'_yx before the solve (o x n)
  MatrixXd force_map_;                   // F (nc x n)
  VectorXd force_offset_;                // f_0 (nc)
  std::vector<Eigen::Matrix3d> axes_;    // per contact [t_1 t_2 n] (world) at the last update
  mutable RowMatrixXd limit_matrix_;     // C, assess()'s workspace
  mutable VectorXd limit_bound_, limit_value_;  // d and C f
};

/// A desired force at a contact: the hybrid position/force control of the stack, a level like any
/// motion task. With the frame the controller's only contact, f = W (A_b qdd + h_b) with
/// W = R^-1 Q_1^T (J_cb^T = Q_1 R, as ContactDynamics reads it), so the rows
///
///   J = W A_b,   drift = W h_b - f_des,   acc = 0   (J qdd + drift = f - f_des)
///
/// ask for f = f_des [N, N m; world axes at the frame]: there is no gain, a force is commanded, not
/// regulated, and the residual a level reports is |f - f_des|. Size 6 (surface: force, torque) or
/// 3 (point).
class ContactForceTask : public Task {
 public:
  ContactForceTask(TaskSettings settings, int frame_id, ContactKind kind);

  void set_target(const ConstVectorRef& force);
  int frame_id() const { return frame_id_; }

 protected:
  void kinematics(const RobotSample& sample, TaskRows& rows) const override;

 private:
  int frame_id_;
  VectorXd target_;
  mutable Eigen::HouseholderQR<MatrixXd> qr_;  // of J_cb^T
  mutable MatrixXd rotation_, force_rows_;     // Q (6 x 6), W (size x 6)
  mutable VectorXd householder_;
};

}  // namespace qpwbc
