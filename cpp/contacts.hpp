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
// contacts pin rank J_cb = rho base directions (J_cb: the base block of J_c, nc x 6; rho from the
// kinds, ContactSet::base_rank). With the complete orthogonal decomposition J_cb = U_1 M V_1^T (the
// pivoted QR J_cb Pi = [U_1 U_2] [R_1; 0], then the QR Pi R_1^T = [V_1 V_2] [T; 0], M = T^T; V_2:
// 6 x o, o = 6 - rho, the free base directions; at rho = 6 the first QR is the form already, with
// V = Pi and M = R_1), every consistent acceleration is
//
//   qdd = [V_2; 0] y + [K; I] x + [k_0; 0],   K = -J_cb^+ J_cr,  k_0 = -J_cb^+ c_c,  J_cb^+ = V_1 T^-T U_1^T,
//
// x = qdd_r and y the base directions the contacts leave free. Projecting the dynamics on these
// directions removes f (J_c N = 0) and leaves S N = [0 I]: the y rows are unactuated and are
// eliminated exactly as the free-floating base is (floating_base.hpp), with A' = N^T A N and
// h' = N^T (A qdd_0 + h):
//
//   A_a = A'_xx - A'_xy A'_yy^-1 A'_yx,   h_a = h'_x - A'_xy A'_yy^-1 h'_y,   Gamma = A_a x + h_a,
//   qdd_b = B x + b_0,   B = K - V_2 A'_yy^-1 A'_yx,   b_0 = k_0 - V_2 A'_yy^-1 h'_y,
//   J qdd + c = (J_r + J_b B) x + (c + J_b b_0)   for task rows J with drift c,
//
// the contact-consistent inertia, bias and Jacobians. No contact (nc = 0) is the free-floating
// reduction. The contact forces follow from the base rows of the dynamics, which the elimination
// left in range(J_cb^T):  f = W (A_b qdd + h_b), W = J_cb^+T  (A_b, h_b: the first six rows), when rho = nc.
// c_c is the classical drift, so J_c qdd + c_c = d/dt (J_c v): the contact's velocity is held (zero
// for a contact at rest, where this is pinocchio's constrained dynamics exactly).
//
// Several contacts (rho < nc: a base direction pinned twice) close a chain: the rows U_2 constrain the
// joints, C_r x + c_r = 0 (C_r = U_2^T J_cr), and carry a force mu = U_2^T f. With C_r^T = [P_perp P] [T; 0],
// x = qdd_r = P w + q_0 and the controlled system is w, of size e = n - (nc - rho):
//
//   A_w = P^T A_x P,  h_w = P^T (A_x q_0 + h_x),  phi = P^T Gamma = A_w w + h_w,  Gamma = P phi + P_perp nu,
//   f = W r_b + U_2 T^-1 P_perp^T (r_r - J_cr^T W r_b),   W = J_cb^+T,   r = A qdd + h - S^T Gamma,
//
// (A_x, h_x the one-contact system above over x); nu = P_perp^T Gamma are internal torques, which
// move nothing (docs/theory.md section 11). C_r is zero outside the support S of the contacts (the
// joints with a column in J_cr: the legs of a robot standing on both feet), so the QR is of its S
// columns only, C_S^T = [Q_perp Q_b] [T; 0], and P = [Q_b 0; 0 I], P_perp = [Q_perp; 0] (rows S,
// then the others, as written; stored in joint order): the products with P are blocks, w = (w_S, qdd_O).
#pragma once

#include <limits>
#include <memory>
#include <string>
#include <vector>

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

/// At most this many contact rows (four surface contacts); J_cb lives in storage of that capacity.
constexpr int kMaxContactRows = 24;
using ContactBaseBlock = Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::ColMajor, kMaxContactRows, 6>;

/// The contacts a controller holds, their rows stacked in order.
class ContactSet {
 public:
  /// Throws std::invalid_argument if a frame id is negative, the contacts have more than
  /// kMaxContactRows rows,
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
  /// The rank of J_cb the kinds give: 6 with a surface or three points, 5 for two points, 3 for one.
  int base_rank() const;

 private:
  std::vector<Contact> contacts_;
  std::vector<int> offsets_;
  int size_ = 0, limit_rows_ = 0;
};

/// The contact-consistent controlled system of the header's comment. Workspaces are sized at
/// construction, the closed chain's QR on the first update() (it is sized by the contacts' support,
/// which is the same at every state); update() allocates nothing after that.
class ContactDynamics : public FormedSystem {
 public:
  ContactDynamics(int nv, std::shared_ptr<const ContactSet> contacts);

  /// The reduction at `sample` (its contact frames sampled first). Throws std::runtime_error if
  /// J_cb does not have the rank the contacts' kinds give it (ContactSet::base_rank), if the closed
  /// chain constrains the joints twice, or if A'_yy or A_c is not positive definite.
  void update(RobotSample& sample);

  const ContactSet& contacts() const { return *contacts_; }
  /// n - e, the internal torques nu (0 unless a contact pins a base direction twice)
  int internal() const { return nr_; }
  /// Gamma = P phi + P_perp nu for the variables w (size()) and internal torques nu (internal()).
  void torque(const ConstVectorRef& x, const ConstVectorRef& internal, VectorRef torque) const;
  /// f (nc) under the full acceleration qdd (nv) and joint torques Gamma (n).
  void contact_force(const ConstVectorRef& acceleration, const ConstVectorRef& torque, VectorRef force) const;
  /// f = F w + F_nu nu + f_0: F (nc x e) and f_0 (nc) written here, the reduction (reduce()) of the
  /// rows M qdd + m_0 of contact_force() ...
  void force_map(Eigen::Ref<RowMatrixXd> map, VectorRef offset) const { reduce(force_rows_, force_bias_, map, offset); }
  /// ... and F_nu = -internal_force_map(), where internal_force_map() = U_2 T^-1 (nc x (n - e)).
  const MatrixXd& internal_force_map() const { return chain_force_; }
  /// The rows C f <= d (contacts().limit_rows() of them, C: rows x nc) in the contacts' axes at the
  /// last update.
  void limit_rows(Eigen::Ref<RowMatrixXd> C, VectorRef d) const;
  /// One report per unilateral contact for the forces f (nc): a row within 1e-6 (1 + |f_i|) of its
  /// bound is active, one past it by more than that is violated (`violation`: the largest excess [N];
  /// a non-finite force is violated by inf).
  void assess(const ConstVectorRef& force, std::vector<LimitReport>& reports) const;

  int size() const override { return e_; }
  int base_size() const override { return 0; }
  void reduce(const ConstMatrixRef& jacobian, const ConstVectorRef& drift, Eigen::Ref<RowMatrixXd> reduced_jacobian,
              VectorRef reduced_drift) const override;
  void full_acceleration(const ConstVectorRef& x, VectorRef acceleration) const override;
  const JointMap* joint_map() const override { return nr_ ? &map_ : nullptr; }

 private:
  std::shared_ptr<const ContactSet> contacts_;
  int n_, nc_, rank_, o_, nr_, e_;  // joints, contact rows, rank J_cb, free base directions, chain rows, variables
  MatrixXd jacobian_;                    // J_c
  VectorXd drift_;                       // c_c
  MatrixXd base_inertia_;                // A_b, the first six rows of A (6 x nv), at the last update
  Vector6d base_nonlinear_;              // h_b
  ContactBaseBlock base_block_;          // J_cb
  // J_cb = U_1 T^T V_1^T from QRs in fixed-capacity storage (no allocation): J_cb Pi = U [R_1; 0],
  // then, at rho < 6 only, Pi R_1^T = V [T; 0]; U = [U_1 U_2] (nc x nc), V = [V_1 V_2] (6 x 6)
  Eigen::ColPivHouseholderQR<ContactBaseBlock> base_qr_;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxContactRows, kMaxContactRows> base_range_;
  Eigen::Matrix<double, 6, Eigen::Dynamic, Eigen::ColMajor, 6, 6> row_space_;  // Pi R_1^T (6 x rho)
  Eigen::HouseholderQR<Eigen::Matrix<double, 6, Eigen::Dynamic, Eigen::ColMajor, 6, 6>> row_qr_;
  Eigen::Matrix<double, 6, 6> base_rotation_;  // V (rho < 6 only)
  MatrixXd base_inverse_, scaled_;       // J_cb^+ = V_1 T^-T U_1^T (6 x nc); T^-T U_1^T
  MatrixXd pinned_;                      // K (6 x n), then B
  VectorXd pinned_offset_;               // k_0 (6), then b_0
  MatrixXd base_rows_;                   // A_bb K + A_br (6 x n)
  Vector6d base_bias_;                   // A_bb k_0 + h_b
  MatrixXd free_base_;                   // A_bb V_2 (6 x o)
  MatrixXd free_inertia_;                // A'_yy (o x o)
  Cholesky free_llt_;
  MatrixXd free_coupling_;               // A'_yx, then A'_yy^-1 A'_yx (o x n)
  VectorXd free_bias_;                   // h'_y, then A'_yy^-1 h'_y (o)
  MatrixXd free_rows_;                   // A'_yx before the solve (o x n)
  MatrixXd x_inertia_;                   // A_x over x = qdd_r (n x n)
  VectorXd x_bias_;                      // h_x
  std::vector<int> support_, others_;    // the joints with a column in J_cr (S, ascending), the others (O)
  MatrixXd support_jacobian_;            // J_cS, the S columns of J_cr (nc x s in nc x n)
  MatrixXd chain_rows_;                  // C_S = U_2^T J_cS (nr x s in nr x n)
  VectorXd chain_drift_;                 // c_r = U_2^T c_c
  Eigen::HouseholderQR<MatrixXd> chain_qr_;  // of C_S^T = Q [T; 0]
  MatrixXd chain_rotation_;              // Q = [Q_perp Q_b] (s x s in n x n)
  VectorXd chain_householder_;
  MatrixXd joint_basis_, internal_basis_;  // P (n x e), P_perp (n x nr)
  VectorXd joint_offset_;                // q_0 (n)
  MatrixXd chain_force_;                 // U_2 T^-1 (nc x nr)
  MatrixXd support_inertia_;             // [A_SS A_SO] of A_x (s x n)
  MatrixXd restricted_;                  // A_SS Q_b (s x (s - nr) in n x n)
  VectorXd support_bias_;                // h_x on S, then h_S - J_cS^T m_0 (s in n)
  MatrixXd base_map_;                    // B_w = B P (6 x e)
  VectorXd base_offset_;                 // b_w = B q_0 + b_0
  MatrixXd force_rows_;                  // M (nc x nv)
  VectorXd force_bias_;                  // m_0 (nc)
  MatrixXd joint_force_, chain_work_;    // A_S - J_cS^T W A_b (s x nv in n x nv); P_perp^T of A_r - J_cr^T W A_b (nr x nv)
  JointMap map_;
  std::vector<Eigen::Matrix3d> axes_;    // per contact [t_1 t_2 n] (world) at the last update
  mutable RowMatrixXd limit_matrix_;     // C, assess()'s workspace
  mutable VectorXd limit_bound_, limit_value_;  // d and C f
  mutable VectorXd internal_torque_, generalized_;  // contact_force()'s nu, torque()'s phi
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
  void sample_inputs(RobotSample& sample) const override { sample.sample_frame(frame_id_); }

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
