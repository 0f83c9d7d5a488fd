// darc's compiled hot path: the rigid Pinocchio plant's control step, the controllers' shared
// kinematics, the literature laws' model terms on the measured state, the sensor model, the batch
// kinematics of the measured EE pose and the metrics, and the reference precompute's Pinocchio loops
// (IK continuation, J/FK, J̇q̇, model terms), each one call from Python (per step, or per block of
// rows). The readable reference is darc_cli/plants/pinocchio.py (PinocchioPlant.step),
// darc_cli/control/runner.py and control/measured.py, and darc_cli/reference_loops.py;
// tests/test_plants_native.py and tests/test_reference_native.py hold the two together (1e-12, the
// IK's q_d to a few ulps of its Newton step).
//
// The models come from Python as Pinocchio's own text serialization (pin.Model.saveToString),
// so the C++ side integrates exactly the model the Python plant built (payload, link scale,
// armature) and nothing crosses the boost::python / nanobind boundary but a string.

#include <pinocchio/config.hpp>
#if PINOCCHIO_VERSION_AT_LEAST(3, 90, 0)  // Pinocchio 4 gathers multibody, spatial and serialization
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/spatial.hpp>
#else
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>
#include <pinocchio/spatial/explog.hpp>
#endif
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/regressor.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <Eigen/LU>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <cmath>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace nb = nanobind;
namespace pin = pinocchio;

using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6R = Eigen::Matrix<double, 6, 6, Eigen::RowMajor>;
using Mat3R = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Mat6xR = Eigen::Matrix<double, 6, Eigen::Dynamic>;

template <auto... Shape>
using In = nb::ndarray<const double, nb::shape<Shape...>, nb::c_contig, nb::device::cpu>;
template <auto... Shape>
using Out = nb::ndarray<double, nb::shape<Shape...>, nb::c_contig, nb::device::cpu>;
using Vec6In = In<6>;
using Vec6Out = Out<6>;
template <auto... Shape>
using RowsIn = nb::ndarray<const double, nb::shape<-1, Shape...>, nb::c_contig, nb::device::cpu>;
template <auto... Shape>
using RowsOut = nb::ndarray<double, nb::shape<-1, Shape...>, nb::c_contig, nb::device::cpu>;
using Rows6In = RowsIn<6>;

static Eigen::Map<const Vec6> map6(const Vec6In& a) { return Eigen::Map<const Vec6>(a.data()); }
static Eigen::Map<Vec6> map6(Vec6Out& a) { return Eigen::Map<Vec6>(a.data()); }

static pin::Model load_model(const std::string& text) {
  pin::Model model;
  model.loadFromString(text);
  if (model.nq != 6 || model.nv != 6)
    throw std::invalid_argument("the native step is compiled for 6-DOF models with nq = nv = 6");
  return model;
}

// The rigid plant of PinocchioPlant.step: classic RK4 over `substeps` steps of h per control
// period, τ and d[k] held, at every stage u = τ − f_v q̇ − f_c tanh(q̇/v_s) − J(q)ᵀ d[k]
// (docs/design.md §4), q̈ = ABA(q, q̇, u) on the empty or loaded truth model of step k.
class RigidStep {
 public:
  RigidStep(const std::string& empty, const std::string& loaded, std::size_t frame,
            In<6> viscous, In<6> coulomb, double inv_vs, double h, int substeps,
            nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> wrench,
            nb::ndarray<const bool, nb::shape<-1>, nb::c_contig, nb::device::cpu> attached,
            In<6> tau_max, bool saturation)
      : empty_(load_model(empty)), loaded_(load_model(loaded)), data_empty_(empty_), data_loaded_(loaded_),
        fid_(frame), viscous_(map6(viscous)), coulomb_(map6(coulomb)), inv_vs_(inv_vs), h_(h),
        substeps_(substeps), tau_max_(map6(tau_max)), saturation_(saturation) {
    if (fid_ >= empty_.frames.size()) throw std::invalid_argument("frame index out of range");
    if (attached.shape(0) != wrench.shape(0)) throw std::invalid_argument("wrench and attached differ in length");
    has_friction_ = viscous_.any() || coulomb_.any();
    const std::size_t n = wrench.shape(0);
    d_.resize(6, static_cast<Eigen::Index>(n));
    wrench_on_.resize(n);
    attached_.resize(n);
    for (std::size_t k = 0; k < n; ++k) {
      bool on = false;
      for (int i = 0; i < 6; ++i) {
        d_(i, static_cast<Eigen::Index>(k)) = wrench.data()[6 * k + i];
        on = on || wrench.data()[6 * k + i] != 0.0;
      }
      wrench_on_[k] = on;
      attached_[k] = attached.data()[k];
    }
    J_.setZero(6, 6);
  }

  // One control period from (q, v) with τ held; a fresh (2, 6) array: rows q(t+dt), q̇(t+dt).
  nb::ndarray<nb::numpy, double, nb::shape<2, 6>> step(std::size_t k, Vec6In tau, Vec6In q0, Vec6In v0) {
    if (k >= attached_.size()) throw std::out_of_range("step index past the run's steps");
    const bool loaded = attached_[k];
    const pin::Model& model = loaded ? loaded_ : empty_;
    pin::Data& data = loaded ? data_loaded_ : data_empty_;
    const Eigen::Map<const Vec6> t(tau.data());
    const bool wrench = wrench_on_[k];
    Vec6 q = map6(q0), v = map6(v0), a1, a2, a3, a4;
    const double h = h_, h2 = h * h;
    auto accel = [&](const Vec6& qi, const Vec6& vi, Vec6& out) {
      Vec6 u = t;
      if (has_friction_) u -= viscous_.cwiseProduct(vi) + coulomb_.cwiseProduct((inv_vs_ * vi).array().tanh().matrix());
      if (wrench) {
        pin::computeFrameJacobian(model, data, qi, fid_, pin::LOCAL_WORLD_ALIGNED, J_);
        u.noalias() -= J_.transpose() * d_.col(static_cast<Eigen::Index>(k));
      }
      out = pin::aba(model, data, qi, vi, u);
    };
    for (int s = 0; s < substeps_; ++s) {
      accel(q, v, a1);
      accel(q + h / 2 * v, v + h / 2 * a1, a2);
      accel(q + h / 2 * v + h2 / 4 * a1, v + h / 2 * a2, a3);
      accel(q + h * v + h2 / 2 * a2, v + h * a3, a4);
      q = q + h * v + h2 / 6 * a1 + h2 / 6 * a2 + h2 / 6 * a3;
      v = v + h / 6 * a1 + h / 3 * a2 + h / 3 * a3 + h / 6 * a4;
    }
    double* buf = new double[12];
    Eigen::Map<Vec6> q_out(buf), v_out(buf + 6);
    q_out = q;
    v_out = v;
    nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    return nb::ndarray<nb::numpy, double, nb::shape<2, 6>>(buf, {2, 6}, owner);
  }

  // PinocchioPlant.saturate: (τ itself, False) when no joint is past its limit, else (clipped copy, True).
  nb::object saturate(nb::object tau_obj) {
    auto tau = nb::cast<Vec6In>(tau_obj);
    const Eigen::Map<const Vec6> t(tau.data());
    if (!saturation_ || !(t.array().abs() > tau_max_.array()).any()) return nb::make_tuple(tau_obj, false);
    double* buf = new double[6];
    Eigen::Map<Vec6> clipped(buf);
    clipped = t.cwiseMax(-tau_max_).cwiseMin(tau_max_);
    nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    return nb::make_tuple(nb::ndarray<nb::numpy, double, nb::shape<6>>(buf, {6}, owner), true);
  }

  std::size_t steps() const { return attached_.size(); }

 private:
  pin::Model empty_, loaded_;
  pin::Data data_empty_, data_loaded_;
  std::size_t fid_;
  Vec6 viscous_, coulomb_;
  double inv_vs_, h_;
  int substeps_;
  Vec6 tau_max_;
  bool saturation_, has_friction_ = false;
  Mat6xR d_;
  std::vector<bool> wrench_on_, attached_;
  pin::Data::Matrix6x J_;
};

// Controller._errors in one call (Eqs. 2–3): FK, J(q) in LOCAL_WORLD_ALIGNED, the SE(3) pose error
// e = (p_d − p, log₃(R_d Rᵀ)), ė = ẋ_d − J q̇, s = ė + Λ e; and J̇ q̇ for computed torque.
class Kinematics {
 public:
  Kinematics(const std::string& model, std::size_t frame) : model_(load_model(model)), data_(model_), fid_(frame) {
    if (fid_ >= model_.frames.size()) throw std::invalid_argument("frame index out of range");
    J_.setZero(6, 6);
    Jdot_.setZero(6, 6);
  }

  void errors(Vec6In q, Vec6In v, In<3> p_d, In<3, 3> R_d, Vec6In xd_dot, Vec6In lambda, Vec6Out e, Vec6Out e_dot,
              Vec6Out s, Out<6, 6> J) {
    compute(q.data(), v.data(), p_d.data(), R_d.data(), xd_dot.data(), lambda.data(), e.data(), e_dot.data(),
            s.data(), J.data());
  }

  // Binds the reference (p_d, R_d, ẋ_d per sample), Λ and the output arrays once, so each step's
  // call passes only (k, q, q̇): converting ten arrays per call cost more than the kinematics.
  void bind(nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu> p_d,
            nb::ndarray<const double, nb::shape<-1, 3, 3>, nb::c_contig, nb::device::cpu> R_d,
            nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> xd_dot, Vec6In lambda,
            Vec6Out e, Vec6Out e_dot, Vec6Out s, Out<6, 6> J) {
    if (R_d.shape(0) != p_d.shape(0) || xd_dot.shape(0) != p_d.shape(0))
      throw std::invalid_argument("the reference arrays differ in length");
    ref_p_ = p_d;
    ref_R_ = R_d;
    ref_xd_ = xd_dot;
    lambda_ = lambda;
    e_ = e;
    e_dot_ = e_dot;
    s_ = s;
    J_out_ = J;
    bound_ = true;
  }

  void errors_at(std::size_t k, Vec6In q, Vec6In v) {
    if (!bound_) throw std::logic_error("Kinematics.bind() first");
    if (k >= ref_p_.shape(0)) throw std::out_of_range("reference sample past the trajectory");
    compute(q.data(), v.data(), ref_p_.data() + 3 * k, ref_R_.data() + 9 * k, ref_xd_.data() + 6 * k, lambda_.data(),
            e_.data(), e_dot_.data(), s_.data(), J_out_.data());
  }

  // J⁻¹ b and J⁻ᵀ b with the J of the last errors() call (its LU computed once, on first use):
  // what np.linalg.solve(J, b) and np.linalg.solve(J.T, b) give, without NumPy's per-call overhead.
  void solve(Vec6In b, Vec6Out out) { map6(out) = lu().solve(map6(b)); }
  void solve_transpose(Vec6In b, Vec6Out out) { map6(out) = lu().transpose().solve(map6(b)); }

  // J̇ q̇: the frame's classical acceleration at zero joint acceleration (TaskSpaceModel.jdot_qdot).
  void jdot_qdot(Vec6In q, Vec6In v, Vec6Out out) {
    pin::forwardKinematics(model_, data_, map6(q), map6(v), Vec6::Zero());
    map6(out) = pin::getFrameClassicalAcceleration(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED).toVector();
  }

  // The frame's pose of every row of q (PinocchioPlant.ee_pose per row): p (n, 3), R (n, 3, 3) row-major.
  void poses(Rows6In q, RowsOut<3> p, RowsOut<3, 3> R) {
    const std::size_t n = q.shape(0);
    if (p.shape(0) != n || R.shape(0) != n) throw std::invalid_argument("q, p and R differ in rows");
    for (std::size_t k = 0; k < n; ++k) {
      pin::forwardKinematics(model_, data_, Eigen::Map<const Vec6>(q.data() + 6 * k));
      const pin::SE3& oMf = pin::updateFramePlacement(model_, data_, fid_);
      Eigen::Map<Eigen::Vector3d>(p.data() + 3 * k) = oMf.translation();
      Eigen::Map<Mat3R>(R.data() + 9 * k) = oMf.rotation();
    }
  }

  // metrics.fk_errors' kinematics per row (computeJointJacobians, updateFramePlacement, getFrameJacobian in
  // LOCAL_WORLD_ALIGNED, as its Python lines): p (n, 3), R (n, 3, 3) and J (n, 6, 6), all row-major.
  void jacobians(Rows6In q, RowsOut<3> p, RowsOut<3, 3> R, RowsOut<6, 6> J) {
    const std::size_t n = q.shape(0);
    if (p.shape(0) != n || R.shape(0) != n || J.shape(0) != n)
      throw std::invalid_argument("q, p, R and J differ in rows");
    for (std::size_t k = 0; k < n; ++k) {
      pin::computeJointJacobians(model_, data_, Eigen::Map<const Vec6>(q.data() + 6 * k));
      const pin::SE3& oMf = pin::updateFramePlacement(model_, data_, fid_);
      Eigen::Map<Eigen::Vector3d>(p.data() + 3 * k) = oMf.translation();
      Eigen::Map<Mat3R>(R.data() + 9 * k) = oMf.rotation();
      J_.setZero();
      pin::getFrameJacobian(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED, J_);
      Eigen::Map<Mat6R>(J.data() + 36 * k) = J_;
    }
  }

  // J̇ q̇ of every row of (q, q̇) into out (n, 6): reference.jdot_qdot's loop.
  void jdot_qdot_rows(Rows6In q, Rows6In v, RowsOut<6> out) {
    const std::size_t n = q.shape(0);
    if (v.shape(0) != n || out.shape(0) != n) throw std::invalid_argument("q, v and out differ in rows");
    for (std::size_t k = 0; k < n; ++k) {
      pin::forwardKinematics(model_, data_, Eigen::Map<const Vec6>(q.data() + 6 * k),
                             Eigen::Map<const Vec6>(v.data() + 6 * k), Vec6::Zero());
      Eigen::Map<Vec6>(out.data() + 6 * k) =
          pin::getFrameClassicalAcceleration(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED).toVector();
    }
  }

  // reference.ik_block's continuation on samples [start, stop) of (P, R) into q_d (the rows before
  // start already hold the continuation's history): per sample the quadratic predictor, one
  // undamped Newton step Δq = J⁻¹ e on Eq. 2's error (PartialPivLU of J), kept when every
  // |Δq_i| < trust. Returns the first sample that needs the full damped IK (a singular J, a
  // non-finite or long step; its q_d row is left alone), or stop when none did.
  std::size_t ik_continue(RowsIn<3> P, RowsIn<3, 3> R, Vec6In q_home, RowsOut<6> q_d, std::size_t start,
                          std::size_t stop, double trust) {
    const std::size_t m = q_d.shape(0);
    if (P.shape(0) != m || R.shape(0) != m) throw std::invalid_argument("P, R and q_d differ in rows");
    if (stop > m || start > stop) throw std::out_of_range("samples [start, stop) outside q_d");
    double* Q = q_d.data();
    auto row = [Q](std::size_t k) { return Eigen::Map<Vec6>(Q + 6 * k); };
    Eigen::Matrix<double, 6, 6> J;
    Eigen::PartialPivLU<Eigen::Matrix<double, 6, 6>> lu;
    Vec6 q, e, dq;
    for (std::size_t k = start; k < stop; ++k) {
      // ik_seed: the same IEEE operations in the same order as its NumPy lines
      if (k >= 3) {
        q = (row(k - 1) - row(k - 2)) * 3.0 + row(k - 3);
      } else if (k == 2) {
        q = 2.0 * row(1) - row(0);
      } else if (k == 1) {
        q = row(0);
      } else {
        q = map6(q_home);
      }
      pin::computeJointJacobians(model_, data_, q);
      const pin::SE3& oMf = pin::updateFramePlacement(model_, data_, fid_);
      e.head<3>() = Eigen::Map<const Eigen::Vector3d>(P.data() + 3 * k) - oMf.translation();
      const Eigen::Matrix3d Rerr = Eigen::Map<const Mat3R>(R.data() + 9 * k) * oMf.rotation().transpose();
      e.tail<3>() = pin::log3(Rerr);
      J_.setZero();
      pin::getFrameJacobian(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED, J_);
      J = J_;
      lu.compute(J);
      if ((lu.matrixLU().diagonal().array() == 0.0).any()) return k;  // singular: LAPACK's info > 0
      dq = lu.solve(e);
      // NaN compares false: a non-finite step is a long one
      if (!(dq.array().abs() < trust).all()) return k;
      row(k) = q + dq;
    }
    return stop;
  }

  // reference.model_terms' per-row loop and solve at the rows' (q, q̇, q̈): the right-hand side
  // [τ_nom | Y_θ] with Y_θ's payload columns J_bodyᵀ Y_body (the last joint's LOCAL Jacobian and its
  // body regressor from the same RNEA pass) and friction columns [diag(q̇), diag(tanh(q̇/v_s))],
  // solved with J⁻ᵀ (PartialPivLU of Jᵀ): F (n, 6) gets J⁻ᵀ τ_nom, Y (n, 6, p) gets J⁻ᵀ Y_θ.
  void model_terms(Rows6In q, Rows6In v, Rows6In a, bool payload, bool friction, double v_s, RowsOut<6> F,
                   nb::ndarray<double, nb::shape<-1, 6, -1>, nb::c_contig, nb::device::cpu> Y) {
    const std::size_t n = q.shape(0);
    const Eigen::Index p = static_cast<Eigen::Index>(Y.shape(2));
    if (v.shape(0) != n || a.shape(0) != n || F.shape(0) != n || Y.shape(0) != n)
      throw std::invalid_argument("q, v, a, F and Y differ in rows");
    if (p != (payload ? 10 : 0) + (friction ? 12 : 0))
      throw std::invalid_argument("Y's columns are not the parameter set's");
    const pin::JointIndex j = model_.frames[fid_].parentJoint;
    using Rhs = Eigen::Matrix<double, 6, Eigen::Dynamic>;
    Rhs rhs(6, 1 + p), out(6, 1 + p);
    pin::Data::Matrix6x J_body(6, model_.nv);
    Eigen::Matrix<double, 6, 6> JT;
    Eigen::PartialPivLU<Eigen::Matrix<double, 6, 6>> lu;
    const Eigen::Index off = payload ? 11 : 1;
    for (std::size_t k = 0; k < n; ++k) {
      const Eigen::Map<const Vec6> qk(q.data() + 6 * k), vk(v.data() + 6 * k), ak(a.data() + 6 * k);
      pin::computeJointJacobians(model_, data_, qk);
      J_.setZero();
      pin::getFrameJacobian(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED, J_);
      JT = J_.transpose();
      if (payload) {
        J_body.setZero();
        pin::getJointJacobian(model_, data_, j, pin::LOCAL, J_body);
      }
      rhs.setZero();
      rhs.col(0) = pin::rnea(model_, data_, qk, vk, ak);
      if (payload) rhs.middleCols<10>(1).noalias() = J_body.transpose() * pin::jointBodyRegressor(model_, data_, j);
      if (friction) {
        for (int i = 0; i < 6; ++i) {
          rhs(i, off + i) = vk[i];
          rhs(i, off + 6 + i) = std::tanh(vk[i] / v_s);
        }
      }
      lu.compute(JT);
      out.noalias() = lu.solve(rhs);
      Eigen::Map<Vec6>(F.data() + 6 * k) = out.col(0);
      Eigen::Map<Eigen::Matrix<double, 6, Eigen::Dynamic, Eigen::RowMajor>>(Y.data() + 6 * p * static_cast<Eigen::Index>(k), 6, p) =
          out.rightCols(p);
    }
  }

  // MeasuredTerms.terms (darc_cli/control/measured.py) in one call, at (q, q̇) with the J of the last
  // errors() call: q̇_r = J⁻¹ ẋ_r, q̈_r = J⁻¹(ẍ_r − J̇ q̇_r); the right-hand side [τ_nom | Y_θ] from three RNEA
  // passes, M q̈_r + g at zero velocity plus ¼ h(q̇ + q̇_r) − ¼ h(q̇ − q̇_r) for C(q, q̇) q̇_r, the payload's
  // columns J_bodyᵀ Y_body from each pass's body regressor, the friction columns [diag(q̇), diag(tanh(q̇/v_s))];
  // solved with J⁻ᵀ: F (6) gets J⁻ᵀ τ_nom, Y (6, p) gets J⁻ᵀ Y_θ. Slotine–Li's and ARC's step.
  void measured_terms(Vec6In q, Vec6In v, Vec6In xr_dot, Vec6In xr_ddot, bool payload, bool friction, double v_s,
                      Vec6Out F, nb::ndarray<double, nb::shape<6, -1>, nb::c_contig, nb::device::cpu> Y) {
    const Eigen::Index p = static_cast<Eigen::Index>(Y.shape(1));
    if (p != (payload ? 10 : 0) + (friction ? 12 : 0))
      throw std::invalid_argument("Y's columns are not the parameter set's");
    const Eigen::Map<const Vec6> qm(q.data()), vm(v.data());
    const auto& lu_J = lu();
    const Vec6 w = lu_J.solve(map6(xr_dot));
    pin::computeJointJacobiansTimeVariation(model_, data_, qm, vm);
    pin::updateFramePlacements(model_, data_);
    Jdot_.setZero();
    pin::getFrameJacobianTimeVariation(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED, Jdot_);
    const Vec6 a = lu_J.solve(map6(xr_ddot) - Jdot_ * w);
    const pin::JointIndex j = model_.frames[fid_].parentJoint;
    if (payload) {
      J_body_.setZero(6, model_.nv);
      pin::getJointJacobian(model_, data_, j, pin::LOCAL, J_body_);
    }
    rhs_.setZero(6, 1 + p);
    Eigen::Matrix<double, 6, 10> Y_body;
    Vec6 tau = pin::rnea(model_, data_, qm, Vec6::Zero(), a);
    if (payload) Y_body = pin::jointBodyRegressor(model_, data_, j);
    tau += 0.25 * pin::rnea(model_, data_, qm, vm + w, Vec6::Zero());
    if (payload) Y_body += 0.25 * pin::jointBodyRegressor(model_, data_, j);
    tau -= 0.25 * pin::rnea(model_, data_, qm, vm - w, Vec6::Zero());
    rhs_.col(0) = tau;
    if (payload) {
      Y_body -= 0.25 * pin::jointBodyRegressor(model_, data_, j);
      rhs_.middleCols<10>(1).noalias() = J_body_.transpose() * Y_body;
    }
    if (friction) {
      const Eigen::Index off = payload ? 11 : 1;
      for (int i = 0; i < 6; ++i) {
        rhs_(i, off + i) = vm[i];
        rhs_(i, off + 6 + i) = std::tanh(vm[i] / v_s);
      }
    }
    const Eigen::Matrix<double, 6, Eigen::Dynamic> out = lu_J.transpose().solve(rhs_);
    map6(F) = out.col(0);
    Eigen::Map<Eigen::Matrix<double, 6, Eigen::Dynamic, Eigen::RowMajor>>(Y.data(), 6, p) = out.rightCols(p);
  }

  // log₃ of every rotation matrix M (n, 3, 3) into out (n, 3): Pinocchio's log3, which pin.log3 calls too
  // (the products R_d Rᵀ stay NumPy's, so the pose error keeps the Python rows' bits).
  static void log3_rows(RowsIn<3, 3> M, RowsOut<3> out) {
    const std::size_t n = M.shape(0);
    if (out.shape(0) != n) throw std::invalid_argument("M and out differ in rows");
    for (std::size_t k = 0; k < n; ++k) {
      const Eigen::Matrix3d Mk = Eigen::Map<const Mat3R>(M.data() + 9 * k);
      Eigen::Map<Eigen::Vector3d>(out.data() + 3 * k) = pin::log3(Mk);
    }
  }

 private:
  void compute(const double* q, const double* v, const double* p_d, const double* R_d, const double* xd_dot,
               const double* lambda, double* e, double* e_dot, double* s, double* J) {
    const Eigen::Map<const Vec6> qm(q), vm(v);
    pin::computeJointJacobians(model_, data_, qm);
    const pin::SE3& oMf = pin::updateFramePlacement(model_, data_, fid_);
    J_.setZero();
    pin::getFrameJacobian(model_, data_, fid_, pin::LOCAL_WORLD_ALIGNED, J_);
    Eigen::Map<Mat6R> J_out(J);
    J_out = J_;
    lu_fresh_ = false;
    Eigen::Map<Vec6> em(e), edm(e_dot), sm(s);
    const Eigen::Map<const Mat3R> Rd(R_d);
    em.head<3>() = Eigen::Map<const Eigen::Vector3d>(p_d) - oMf.translation();
    const Eigen::Matrix3d Rerr = Rd * oMf.rotation().transpose();
    em.tail<3>() = pin::log3(Rerr);
    edm = Eigen::Map<const Vec6>(xd_dot) - J_ * vm;
    sm = Eigen::Map<const Vec6>(lambda).cwiseProduct(em) + edm;
  }

  const Eigen::PartialPivLU<Eigen::Matrix<double, 6, 6>>& lu() {
    if (!lu_fresh_) {
      lu_.compute(J_);
      lu_fresh_ = true;
    }
    return lu_;
  }

  pin::Model model_;
  pin::Data data_;
  std::size_t fid_;
  pin::Data::Matrix6x J_, Jdot_, J_body_;
  Eigen::Matrix<double, 6, Eigen::Dynamic> rhs_;
  Eigen::PartialPivLU<Eigen::Matrix<double, 6, 6>> lu_;
  bool lu_fresh_ = false;
  nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu> ref_p_;
  nb::ndarray<const double, nb::shape<-1, 3, 3>, nb::c_contig, nb::device::cpu> ref_R_;
  nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> ref_xd_;
  Vec6In lambda_;
  Vec6Out e_, e_dot_, s_;
  Out<6, 6> J_out_;
  bool bound_ = false;
};

// truth.Sensing.measure: the encoder q_m = round(q / r) r (r > 0; round half to even, as NumPy's
// round), the velocity q̇ + noise, or with the filter y_k = y_{k−1} + α ((q_m,k − q_m,k−1)/dt − y_{k−1})
// + noise, its state at rest until the first reading. The same IEEE operations in the same order
// as the Python lines, so the same bits. The noise rows are a window [k0, k0 + n) held by reference.
class Sensor {
 public:
  Sensor(double resolution, bool filtered, double alpha, double dt)
      : resolution_(resolution), alpha_(alpha), dt_(dt), filtered_(filtered) {}

  void set_noise(std::size_t k0, Rows6In noise) {
    noise_ = noise;
    k0_ = k0;
    n_ = noise.shape(0);
  }

  // (q_m, v_m) of step k as a fresh (2, 6) array, or None when k is outside the noise window held.
  std::optional<nb::ndarray<nb::numpy, double, nb::shape<2, 6>>> measure(std::size_t k, Vec6In q, Vec6In v) {
    if (k < k0_ || k - k0_ >= n_) return std::nullopt;
    double* buf = new double[12];
    Eigen::Map<Vec6> q_m(buf), v_m(buf + 6);
    const Eigen::Map<const Vec6> noise(noise_.data() + 6 * (k - k0_));
    if (filtered_ && has_last_ && last_k_ == k) {  // asked twice for one step: the same reading
      q_m = last_q_;
      v_m = last_v_;
    } else {
      const Eigen::Map<const Vec6> qi(q.data()), vi(v.data());
      if (resolution_ > 0) {
        for (int j = 0; j < 6; ++j) q_m[j] = std::nearbyint(qi[j] / resolution_) * resolution_;
      } else {
        q_m = qi;
      }
      if (filtered_) {
        if (!has_prev_) {
          prev_ = q_m;
          y_ = vi;
          has_prev_ = true;
        }
        const Vec6 raw = (q_m - prev_) / dt_;
        y_ = y_ + alpha_ * (raw - y_);
        prev_ = q_m;
        v_m = y_ + noise;
        last_q_ = q_m;
        last_v_ = v_m;
        last_k_ = k;
        has_last_ = true;
      } else {
        v_m = vi + noise;
      }
    }
    nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    return nb::ndarray<nb::numpy, double, nb::shape<2, 6>>(buf, {2, 6}, owner);
  }

  void reset() { has_prev_ = has_last_ = false; }

 private:
  double resolution_, alpha_, dt_;
  bool filtered_, has_prev_ = false, has_last_ = false;
  Rows6In noise_;
  std::size_t k0_ = 0, n_ = 0, last_k_ = 0;
  Vec6 prev_, y_, last_q_, last_v_;
};

// scipy.signal.lfilter along axis 0 of x (n, m), its direct form II transposed in its operation order
// (coefficients divided by a[0] first, then per sample y = z₀ + b₀x, zᵢ = zᵢ₊₁ + x bᵢ₊₁ − y aᵢ₊₁, the last
// z = x b − y a), so every bit is SciPy's (tests compare); z (order, m) is the state, read and updated.
// The band-limited disturbance draws go through it: SciPy's signal package costs ≈ 1.5 s of CPU to import.
static void lfilter(nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu> b,
                    nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu> a,
                    nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu> x,
                    nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu> z,
                    nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu> y) {
  const std::size_t len = b.shape(0), n = x.shape(0), m = x.shape(1);
  if (len < 2 || a.shape(0) != len) throw std::invalid_argument("b and a must have the same length, at least 2");
  if (z.shape(0) != len - 1 || z.shape(1) != m) throw std::invalid_argument("z must be (len(b) - 1, columns of x)");
  if (y.shape(0) != n || y.shape(1) != m) throw std::invalid_argument("x and y differ in shape");
  std::vector<double> bn(len), an(len);
  for (std::size_t i = 0; i < len; ++i) {
    bn[i] = b.data()[i] / a.data()[0];
    an[i] = a.data()[i] / a.data()[0];
  }
  double* zs = z.data();
  for (std::size_t c = 0; c < m; ++c) {
    for (std::size_t k = 0; k < n; ++k) {
      const double xk = x.data()[k * m + c];
      const double yk = zs[c] + bn[0] * xk;
      y.data()[k * m + c] = yk;
      for (std::size_t i = 0; i + 2 < len; ++i) zs[i * m + c] = zs[(i + 1) * m + c] + xk * bn[i + 1] - yk * an[i + 1];
      zs[(len - 2) * m + c] = xk * bn[len - 1] - yk * an[len - 1];
    }
  }
}

NB_MODULE(_native, m) {
  m.doc() = "darc's compiled rigid plant step and controller kinematics";
  m.attr("pinocchio_version") = PINOCCHIO_VERSION;
  m.attr("interface") = 7;  // darc_cli/native.py INTERFACE: what this module offers (a stale build is refused)
  nb::class_<RigidStep>(m, "RigidStep")
      .def(nb::init<const std::string&, const std::string&, std::size_t, In<6>, In<6>, double, double, int,
                    nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const bool, nb::shape<-1>, nb::c_contig, nb::device::cpu>, In<6>, bool>(),
           nb::arg("empty"), nb::arg("loaded"), nb::arg("frame"), nb::arg("viscous"), nb::arg("coulomb"),
           nb::arg("inv_vs"), nb::arg("h"), nb::arg("substeps"), nb::arg("wrench"), nb::arg("attached"),
           nb::arg("tau_max"), nb::arg("saturation"))
      .def("step", &RigidStep::step, nb::arg("k"), nb::arg("tau"), nb::arg("q"), nb::arg("v"))
      .def("saturate", &RigidStep::saturate, nb::arg("tau"))
      .def_prop_ro("steps", &RigidStep::steps);
  nb::class_<Kinematics>(m, "Kinematics")
      .def(nb::init<const std::string&, std::size_t>(), nb::arg("model"), nb::arg("frame"))
      .def("errors", &Kinematics::errors, nb::arg("q"), nb::arg("v"), nb::arg("p_d"), nb::arg("R_d"),
           nb::arg("xd_dot"), nb::arg("Lambda"), nb::arg("e"), nb::arg("e_dot"), nb::arg("s"), nb::arg("J"))
      .def("bind", &Kinematics::bind, nb::arg("p_d"), nb::arg("R_d"), nb::arg("xd_dot"), nb::arg("Lambda"),
           nb::arg("e"), nb::arg("e_dot"), nb::arg("s"), nb::arg("J"))
      .def("errors_at", &Kinematics::errors_at, nb::arg("k"), nb::arg("q"), nb::arg("v"))
      .def("solve", &Kinematics::solve, nb::arg("b"), nb::arg("out"))
      .def("solve_transpose", &Kinematics::solve_transpose, nb::arg("b"), nb::arg("out"))
      .def("jdot_qdot", &Kinematics::jdot_qdot, nb::arg("q"), nb::arg("v"), nb::arg("out"))
      .def("poses", &Kinematics::poses, nb::arg("q"), nb::arg("p"), nb::arg("R"))
      .def("jacobians", &Kinematics::jacobians, nb::arg("q"), nb::arg("p"), nb::arg("R"), nb::arg("J"))
      .def("jdot_qdot_rows", &Kinematics::jdot_qdot_rows, nb::arg("q"), nb::arg("v"), nb::arg("out"))
      .def("ik_continue", &Kinematics::ik_continue, nb::arg("P"), nb::arg("R"), nb::arg("q_home"), nb::arg("q_d"),
           nb::arg("start"), nb::arg("stop"), nb::arg("trust"))
      .def("model_terms", &Kinematics::model_terms, nb::arg("q"), nb::arg("v"), nb::arg("a"), nb::arg("payload"),
           nb::arg("friction"), nb::arg("v_s"), nb::arg("F"), nb::arg("Y"))
      .def("measured_terms", &Kinematics::measured_terms, nb::arg("q"), nb::arg("v"), nb::arg("xr_dot"),
           nb::arg("xr_ddot"), nb::arg("payload"), nb::arg("friction"), nb::arg("v_s"), nb::arg("F"), nb::arg("Y"))
      .def_static("log3_rows", &Kinematics::log3_rows, nb::arg("M"), nb::arg("out"));
  nb::class_<Sensor>(m, "Sensor")
      .def(nb::init<double, bool, double, double>(), nb::arg("resolution"), nb::arg("filtered"), nb::arg("alpha"),
           nb::arg("dt"))
      .def("set_noise", &Sensor::set_noise, nb::arg("k0"), nb::arg("noise"))
      .def("measure", &Sensor::measure, nb::arg("k"), nb::arg("q"), nb::arg("v"))
      .def("reset", &Sensor::reset);
  m.def("lfilter", &lfilter, nb::arg("b"), nb::arg("a"), nb::arg("x"), nb::arg("z"), nb::arg("y"));
}
