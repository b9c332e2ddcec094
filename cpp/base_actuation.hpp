// What acts on the floating base, and the controlled system it leaves (docs/theory.md, section 10).
//
// The dynamics are  A qdd + h = [w; Gamma],  w the base wrench in the base frame (force, then
// torque about the base origin), as pinocchio's free-flyer joint takes it. Three kinds:
//
//   free_floating:  w = 0 (the paper's case);
//   wrench_box:     w_lo <= w <= w_hi per axis (an ideal six-axis actuator; +-inf allowed);
//   thrusters:      w = B u, u_min <= u <= u_max, one column of B per thruster i at position p_i
//                   with unit direction d_i in the base frame and torque coefficient c_i [m]
//                   (signed by the spin: the drag torque of the rotor is c_i u_i d_i):
//                   B_i = [d_i ; p_i x d_i + c_i d_i].
//
// The actuated wrench directions are P (6 x r), an orthonormal basis of range(B) (P = I for a
// box, empty when free floating); P_perp (6 x (6 - r)) completes it: P_perp^T w = 0 always, those
// are the wrenches the base cannot produce.
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Core>

#include "command.hpp"
#include "contacts.hpp"
#include "controlled_system.hpp"
#include "floating_base.hpp"
#include "robot_sample.hpp"

namespace qpwbc {

enum class BaseKind { free_floating, wrench_box, thrusters };

/// One thruster or rotor, in the base frame: thrust u [N] along `direction` (unit) at `position` [m];
/// drag torque torque_coefficient * u along `direction` [m]; min_thrust <= u <= max_thrust [N].
struct Thruster {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  Eigen::Vector3d direction = Eigen::Vector3d::UnitZ();
  double torque_coefficient = 0.0;
  double min_thrust = 0.0;
  double max_thrust = 0.0;
};

class BaseActuation {
 public:
  /// w = 0.
  static BaseActuation free_floating();
  /// lower <= w <= upper per axis (force x y z [N], torque x y z [N m]); throws std::invalid_argument
  /// unless lower <= upper with no NaN.
  static BaseActuation wrench_box(const Vector6d& lower, const Vector6d& upper);
  /// w = B u with B from `thrusters`; throws std::invalid_argument on a direction that is not unit
  /// length, non-finite data or bounds outside 0 <= min <= max.
  static BaseActuation thrusters(const std::vector<Thruster>& thrusters);

  BaseKind kind() const { return kind_; }
  /// r: the number of independent wrench directions the base produces (rank B; 6 for a box).
  int actuated() const { return int(actuated_.cols()); }
  int thruster_count() const { return int(allocation_.cols()); }
  const Matrix6Xd& actuated_directions() const { return actuated_; }      ///< P (6 x r), orthonormal
  const Matrix6Xd& unactuated_directions() const { return unactuated_; }  ///< P_perp (6 x (6 - r))
  const Matrix6Xd& allocation() const { return allocation_; }             ///< B (6 x k)
  const Vector6d& wrench_lower() const { return wrench_lower_; }
  const Vector6d& wrench_upper() const { return wrench_upper_; }
  const VectorXd& thrust_lower() const { return thrust_lower_; }
  const VectorXd& thrust_upper() const { return thrust_upper_; }
  /// base.active and base.violation from base.thrust (thrusters) or base.wrench (box): a bound
  /// within 1e-6 (relative) is active, the violation is the largest excess (0 when free floating).
  void assess(BaseCommand& base) const;

 private:
  explicit BaseActuation(BaseKind kind);
  /// P and P_perp from the SVD of `wrenches` (6 x k): singular values above 1e-9 times the largest.
  void set_directions(const Matrix6Xd& wrenches);

  BaseKind kind_;
  Matrix6Xd actuated_, unactuated_, allocation_;
  Vector6d wrench_lower_ = Vector6d::Zero(), wrench_upper_ = Vector6d::Zero();
  VectorXd thrust_lower_, thrust_upper_;
};

/// The reduction of  A qdd + h = [P f_b; Gamma]  to x = (P^T qdd_b, qdd_r) for r >= 1 actuated base
/// directions. With T = [P_perp P] (6 x 6, orthogonal) rotating the base coordinates, A' = T_nv^T A T_nv
/// and h' = T_nv^T h (T_nv = blockdiag(T, I_n)) split into the unactuated block (o, the 6 - r rows
/// P_perp^T) and the actuated one (a, size r + n):
///
///   A_a = A'_aa - A'_ao A'_oo^-1 A'_oa,    h_a = h'_a - A'_ao A'_oo^-1 h'_o,
///   qdd'_o = -A'_oo^-1 (A'_oa x + h'_o),    qdd_b = P_perp qdd'_o + P x_b,   qdd_r = x_r,
///   J_a = J'_a - J'_o A'_oo^-1 A'_oa,      c_a = c - J'_o A'_oo^-1 h'_o   (J' = J T_nv).
///
/// r = 6 (P = I): no unactuated block, A_a = A, h_a = h, J_a = J. Workspaces are sized at
/// construction; update() does not allocate.
class ActuatedDynamics : public FormedSystem {
 public:
  ActuatedDynamics(int nv, const BaseActuation& base);

  /// The reduction at one state from A (symmetric, nv x nv) and h; false if A'_oo or A_a is not
  /// positive definite.
  bool update(const ConstMatrixRef& inertia, const ConstVectorRef& nonlinear);

  int size() const override { return int(inertia_.rows()); }
  int base_size() const override { return r_; }
  void reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift, Eigen::Ref<RowMatrixXd> reduced_jacobian,
              VectorRef reduced_drift) const override;
  void full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const override;

 private:
  int n_, r_, o_;  // o = 6 - r unactuated directions
  Eigen::Matrix<double, 6, 6> rotation_;  // T = [P_perp P]
  MatrixXd rotated_;                // A' (nv x nv)
  VectorXd rotated_bias_;           // h'
  Cholesky unactuated_llt_;  // A'_oo
  MatrixXd coupling_;               // A'_oo^-1 A'_oa (o x (r + n))
  VectorXd coupling_bias_;          // A'_oo^-1 h'_o (o)
  Matrix6Xd actuated_directions_;   // P
  Matrix6Xd base_coupling_;         // P_perp A'_oo^-1 A'_oa (6 x (r + n))
  Vector6d base_bias_;              // P_perp A'_oo^-1 h'_o
};

/// A controller's view of what acts on its base at every step: the system it controls (the
/// sample's free-floating reduction, an ActuatedDynamics of its own, or with contacts their
/// ContactDynamics), the point it starts from, the cascade's hard base rows, and the command's
/// base wrench, thrust and contact forces. Per step, nothing allocates.
///
/// The cascade's variables besides x are, for thrusters, the internal thrusts nu (k - r): with
/// M = (P^T B)^+ (k x r) and N (k x (k - r)) an orthonormal basis of null(P^T B),
///
///   u = M f_b + N nu,     f_b = (A_a x + h_a)_b,
///
/// so that every (x, nu) allocates exactly (P^T B u = f_b: no equality row) and nu, orthogonal to
/// x, leaves the controlled system's metric alone (docs/theory.md, section 10). Four parallel rotors
/// or six tilted ones (k = r) have no nu; twelve thrusters of rank 6 have six.
class ActuatedBase {
 public:
  /// For n joints, `base` (null: free floating) and `contacts` (null or empty: none). Throws
  /// std::invalid_argument for contacts with an actuated base (not supported).
  ActuatedBase(int n, std::shared_ptr<const BaseActuation> base, std::shared_ptr<const ContactSet> contacts = nullptr);

  const BaseActuation& actuation() const { return *base_; }
  /// r + n, the controlled system's size (with contacts e, the joints' motions the contacts leave)
  int system_size() const { return contact_ ? contact_->size() : n_ + base_->actuated(); }
  /// k - r for thrusters (the thrust combinations that produce no wrench), n - e internal torques
  /// for contacts that close a chain, else 0
  int internal() const { return contact_ ? contact_->internal() : int(internal_directions_.cols()); }
  /// Contacts that close a chain: nu are internal torques, which only the torque and contact rows
  /// read and which start at 0 (no base row: contacts hold a free-floating base only)
  bool closes_chain() const { return contact_ && contact_->internal() > 0; }
  /// r + n + (k - r): the cascade's variables (x, then nu)
  int variables() const { return system_size() + internal(); }
  /// hard rows the cascade adds: a box's 6 rows on f_b, or k thrust bounds
  int rows() const;
  /// The contacts' rows C f <= d (0 without contacts, or with bilateral ones only)
  int contact_limit_rows() const { return contact_ ? contact_->contacts().limit_rows() : 0; }
  /// Sizes `command`'s contact forces and names its contact reports (one per unilateral contact).
  void size_contacts(Command& command) const;
  /// The reports of the unilateral contacts (size_contacts' names) for the forces f at the last update.
  void assess_contacts(const ConstVectorRef& force, std::vector<LimitReport>& reports) const;

  /// The controlled system at `sample` (throws std::runtime_error if the actuated or contact
  /// reduction is not positive definite, or the contacts are rank deficient).
  const ControlledSystem& update(RobotSample& sample);
  /// The cascade's start point: Gamma = 0 with the base at w_0 = clamp(0, w_lo, w_hi) (box) or
  /// u = u_min (thrusters): x = A_a^-1 (f_0 - h_a) (system_size()) and nu = N^T u_min (internal()).
  /// It satisfies every hard base row.
  void start(const ControlledSystem& system, VectorRef x, VectorRef nu) const;
  /// The cascade's base rows lo <= G_z z + G_nu nu <= hi in the metric coordinates z = U x of
  /// `system` (A_a = U^T U = L L^T, f = L z + h_a; rows() of them; G_z: rows() x system_size(),
  /// G_nu: rows() x internal()), never relaxed, read off the factor L:
  ///   box:        w_lo - h_a,b <= L_b z <= w_hi - h_a,b                      (f_b = w, P = I)
  ///   thrusters:  u_min - M h_a,b <= M L_b z + N nu <= u_max - M h_a,b       (u = M f_b + N nu)
  /// with L_b the first r rows of L, lower triangular: nonzero in its first r columns only.
  void metric_bounds(const ControlledSystem& system, Eigen::Ref<RowMatrixXd> G_z, Eigen::Ref<RowMatrixXd> G_nu,
                     VectorRef lo, VectorRef hi) const;
  /// The cascade's contact rows in the metric coordinates z (contact_limit_rows() of them; G: rows x
  /// variables()): C f <= d with f = F x + F_nu nu + f_0 and x = U^-1 z, i.e.
  /// C F U^-1 z + C F_nu nu <= d - C f_0 (lo = -inf). Relaxable: a contact that cannot hold slips, and
  /// the least violation says by how much.
  void contact_bounds(const ConstRowMatrixRef& U_inverse, Eigen::Ref<RowMatrixXd> G, VectorRef lo, VectorRef hi);
  /// The command from the generalized forces f (system_size()) and command.acceleration, already
  /// set: Gamma = f_r (P f in a closed chain, no internal torque), w = P f_b; thrusters get the
  /// minimum-norm allocation u = B^+ w (analytic: bounds reported, not imposed); the contact forces
  /// from the acceleration and the torques.
  void output_force(const ControlledSystem& system, const ConstVectorRef& force, Command& command);
  /// The command from the cascade's variables x (system_size()) and nu (internal()): Gamma = f_r(x)
  /// (P f(x) + P_perp nu in a closed chain); u = M f_b + N nu clamped to its bounds (box: w
  /// clamped), w = B u, and x recomputed from (P^T w, Gamma) so that qdd is what the sent command
  /// produces: rnea(q, v, qdd) = [w; Gamma] (+ J_c^T f with contacts, f read from qdd and Gamma).
  void output_variables(const ControlledSystem& system, const ConstVectorRef& x, const ConstVectorRef& nu,
                        Command& command);
  /// qdd (and the contact forces) from the command as it stands, after its torques moved:
  /// x = A_a^-1 ([P^T w; phi] - h_a), phi = Gamma, or P^T Gamma in a closed chain (Gamma = P phi + P_perp nu).
  void resend(const ControlledSystem& system, Command& command);

 private:
  /// The contact forces from command.acceleration, and their reports.
  void output_contacts(Command& command) const;
  /// w = B u (or the box's w), the report of the base bounds, qdd from x.
  void finish(const ControlledSystem& system, Command& command);

  int n_;
  std::shared_ptr<const BaseActuation> base_;
  std::unique_ptr<ActuatedDynamics> actuated_;  // null when free floating
  std::unique_ptr<ContactDynamics> contact_;    // null without contacts
  RowMatrixXd limit_matrix_;                    // C (rows x nc)
  VectorXd limit_bound_;                        // d
  RowMatrixXd force_map_, metric_force_;        // F and F U^-1 (nc x e)
  VectorXd force_offset_;                       // f_0
  MatrixXd allocation_inverse_;   // B^+ (k x 6)
  MatrixXd reduced_allocation_;   // P^T B (r x k)
  MatrixXd thrust_map_;           // M = (P^T B)^+ (k x r)
  MatrixXd internal_directions_;  // N (k x (k - r)), orthonormal, P^T B N = 0
  VectorXd force_, x_;            // workspaces: f and x (system_size())
};

}  // namespace qpwbc
