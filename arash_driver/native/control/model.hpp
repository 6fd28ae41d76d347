// Rigid-body model of the console on Pinocchio's C++ API: the expanded tree of the generated
// URDF (joints phi, psi, coupler_a, coupler_b, d; mimic tags ignored) with the constant map
// q_tree = G q, as arash_dynamics.ConsoleModel builds it in Python (the tests compare the two).
// Joint order [phi, psi, d], SI units. Built once (allocates); every query afterwards works in
// buffers allocated at construction: safe on the 1 kHz path. Not thread-safe: one per thread.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <string>

namespace arash {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

class ModelError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Model {
 public:
  // urdf_xml: the URDF text; gravity: |g| [m/s^2] along -z of the URDF's world frame;
  // tip_frame, base_frame: frame names (Cartesian results are in base_frame).
  // Throws ModelError for a URDF that does not parse or lacks a joint or frame.
  Model(const std::string& urdf_xml, double gravity, const std::string& tip_frame, const std::string& base_frame);
  Model(const Model& other);
  Model& operator=(const Model&) = delete;
  ~Model();

  // M(q), C(q, qd), g(q) in one pass (eq. 11).
  void dynamics_terms(const Vec3& q, const Vec3& qd, Mat3& mass, Mat3& coriolis, Vec3& gravity);
  Mat3 mass_matrix(const Vec3& q);
  Vec3 gravity(const Vec3& q);
  // C(q, qd) qd + g(q)
  Vec3 nonlinear_effects(const Vec3& q, const Vec3& qd);
  // tau = M qdd + C qd + g by recursive Newton-Euler on the tree.
  Vec3 inverse_dynamics(const Vec3& q, const Vec3& qd, const Vec3& qdd);
  // Tip position [m] in the base frame, and the joint torques J_v(q)^T F of a tip force F [N]
  // given in the base frame.
  Vec3 tip_position(const Vec3& q);
  Vec3 tip_force_torque(const Vec3& q, const Vec3& force);
  // Tip position [m] and the linear Jacobian J_v(q) = d p / d q (3 x 3, base frame) in one
  // pass: the tip's velocity is J_v qd and a tip force F maps to the joints as J_v^T F.
  void tip_kinematics(const Vec3& q, Vec3& position, Mat3& jacobian);
  double potential_energy(const Vec3& q);

  int tree_dofs() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace arash
