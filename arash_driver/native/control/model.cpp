#include "control/model.hpp"

#include <map>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/energy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/parsers/urdf.hpp>

namespace arash {

namespace {
// Tree joint -> (console joint, sign): the couplers turn by -psi (q_tree = G q).
const std::map<std::string, std::pair<int, double>> kTreeMap = {{"phi", {0, 1.0}},
                                                                {"psi", {1, 1.0}},
                                                                {"coupler_a_joint", {1, -1.0}},
                                                                {"coupler_b_joint", {1, -1.0}},
                                                                {"d", {2, 1.0}}};
}  // namespace

struct Model::Impl {
  pinocchio::Model model;
  pinocchio::Data data;
  Eigen::MatrixXd G;          // nv x 3
  Eigen::MatrixXd GT;         // 3 x nv
  Eigen::MatrixXd tree_by_G;  // nv x 3 scratch
  Eigen::VectorXd qt, vt, at;
  Eigen::Matrix<double, 6, Eigen::Dynamic> jacobian;  // 6 x nv scratch
  Mat3 base_from_world;
  pinocchio::FrameIndex tip = 0;

  Impl() = default;
  Impl(const Impl& other)
      : model(other.model),
        data(other.model),
        G(other.G),
        GT(other.GT),
        tree_by_G(other.tree_by_G),
        qt(other.qt),
        vt(other.vt),
        at(other.at),
        jacobian(other.jacobian),
        base_from_world(other.base_from_world),
        tip(other.tip) {}

  void tree_state(const Vec3& q) { qt.noalias() = G * q; }
  void tree_state(const Vec3& q, const Vec3& qd) {
    qt.noalias() = G * q;
    vt.noalias() = G * qd;
  }
  // G^T S G for the symmetric S whose upper triangle crba filled.
  void project_mass(Mat3& out) {
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    tree_by_G.noalias() = data.M.lazyProduct(G);
    out.noalias() = GT.lazyProduct(tree_by_G);
  }
};

Model::Model(const std::string& urdf_xml, double gravity, const std::string& tip_frame, const std::string& base_frame)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  try {
    pinocchio::urdf::buildModelFromXML(urdf_xml, m.model);
  } catch (const std::exception& exc) {
    throw ModelError(std::string("URDF does not build a Pinocchio model: ") + exc.what());
  }
  if (m.model.nq != m.model.nv) throw ModelError("the console's tree must have only 1-dof joints");
  m.model.gravity.linear(Eigen::Vector3d(0.0, 0.0, -gravity));
  m.data = pinocchio::Data(m.model);
  m.G = Eigen::MatrixXd::Zero(m.model.nv, 3);
  for (pinocchio::JointIndex joint = 1; joint < static_cast<pinocchio::JointIndex>(m.model.njoints); ++joint) {
    const auto found = kTreeMap.find(m.model.names[joint]);
    if (found == kTreeMap.end()) throw ModelError("unexpected joint in the URDF: " + m.model.names[joint]);
    m.G(m.model.joints[joint].idx_v(), found->second.first) = found->second.second;
  }
  m.GT = m.G.transpose();
  m.tree_by_G = Eigen::MatrixXd::Zero(m.model.nv, 3);
  m.qt = Eigen::VectorXd::Zero(m.model.nq);
  m.vt = Eigen::VectorXd::Zero(m.model.nv);
  m.at = Eigen::VectorXd::Zero(m.model.nv);
  m.jacobian = Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, m.model.nv);
  if (!m.model.existFrame(tip_frame)) throw ModelError("no frame '" + tip_frame + "' in the URDF");
  if (!m.model.existFrame(base_frame)) throw ModelError("no frame '" + base_frame + "' in the URDF");
  m.tip = m.model.getFrameId(tip_frame);
  const auto base = m.model.getFrameId(base_frame);
  pinocchio::framesForwardKinematics(m.model, m.data, pinocchio::neutral(m.model));
  m.base_from_world = m.data.oMf[base].rotation().transpose();
}

Model::Model(const Model& other) : impl_(std::make_unique<Impl>(*other.impl_)) {}
Model::~Model() = default;

int Model::tree_dofs() const { return impl_->model.nv; }

void Model::dynamics_terms(const Vec3& q, const Vec3& qd, Mat3& mass, Mat3& coriolis, Vec3& gravity) {
  Impl& m = *impl_;
  m.tree_state(q, qd);
  pinocchio::crba(m.model, m.data, m.qt);
  m.project_mass(mass);
  pinocchio::computeCoriolisMatrix(m.model, m.data, m.qt, m.vt);
  m.tree_by_G.noalias() = m.data.C.lazyProduct(m.G);
  coriolis.noalias() = m.GT.lazyProduct(m.tree_by_G);
  pinocchio::computeGeneralizedGravity(m.model, m.data, m.qt);
  gravity.noalias() = m.GT.lazyProduct(m.data.g);
}

Mat3 Model::mass_matrix(const Vec3& q) {
  Impl& m = *impl_;
  m.tree_state(q);
  pinocchio::crba(m.model, m.data, m.qt);
  Mat3 mass;
  m.project_mass(mass);
  return mass;
}

Vec3 Model::gravity(const Vec3& q) {
  Impl& m = *impl_;
  m.tree_state(q);
  pinocchio::computeGeneralizedGravity(m.model, m.data, m.qt);
  Vec3 out;
  out.noalias() = m.GT.lazyProduct(m.data.g);
  return out;
}

Vec3 Model::nonlinear_effects(const Vec3& q, const Vec3& qd) {
  Impl& m = *impl_;
  m.tree_state(q, qd);
  pinocchio::nonLinearEffects(m.model, m.data, m.qt, m.vt);
  Vec3 out;
  out.noalias() = m.GT.lazyProduct(m.data.nle);
  return out;
}

Vec3 Model::inverse_dynamics(const Vec3& q, const Vec3& qd, const Vec3& qdd) {
  Impl& m = *impl_;
  m.tree_state(q, qd);
  m.at.noalias() = m.G * qdd;
  pinocchio::rnea(m.model, m.data, m.qt, m.vt, m.at);
  Vec3 out;
  out.noalias() = m.GT.lazyProduct(m.data.tau);
  return out;
}

Vec3 Model::tip_position(const Vec3& q) {
  Impl& m = *impl_;
  m.tree_state(q);
  pinocchio::forwardKinematics(m.model, m.data, m.qt);
  const auto& placement = pinocchio::updateFramePlacement(m.model, m.data, m.tip);
  return m.base_from_world * placement.translation();
}

Vec3 Model::tip_force_torque(const Vec3& q, const Vec3& force) {
  Impl& m = *impl_;
  m.tree_state(q);
  m.jacobian.setZero();
  pinocchio::computeFrameJacobian(m.model, m.data, m.qt, m.tip, pinocchio::LOCAL_WORLD_ALIGNED, m.jacobian);
  // Linear rows in the world frame; the force is in the base frame: F_world = R_wb F_base.
  const Vec3 force_world = m.base_from_world.transpose() * force;
  m.at.noalias() = m.jacobian.topRows<3>().transpose() * force_world;
  Vec3 out;
  out.noalias() = m.GT.lazyProduct(m.at);
  return out;
}

void Model::tip_kinematics(const Vec3& q, Vec3& position, Mat3& jacobian) {
  Impl& m = *impl_;
  m.tree_state(q);
  m.jacobian.setZero();
  // (runs the forward kinematics of the joints, then the tip frame's Jacobian)
  pinocchio::computeFrameJacobian(m.model, m.data, m.qt, m.tip, pinocchio::LOCAL_WORLD_ALIGNED, m.jacobian);
  const auto& placement = pinocchio::updateFramePlacement(m.model, m.data, m.tip);
  position.noalias() = m.base_from_world * placement.translation();
  // d p_world / d q_tree G = d p_world / d q; rotated into the base frame (fixed-size: no heap).
  Mat3 world;
  world.noalias() = m.jacobian.topRows<3>().lazyProduct(m.G);
  jacobian.noalias() = m.base_from_world * world;
}

double Model::potential_energy(const Vec3& q) {
  Impl& m = *impl_;
  m.tree_state(q);
  return pinocchio::computePotentialEnergy(m.model, m.data, m.qt);
}

}  // namespace arash
