// The finger's 1 ms control step in C++: classical RK4 with N substeps around Pinocchio's ABA.
//
// finger_rl/sim/native_step.py builds and loads this file; read its docstring first. The step is
// FingerDynamics.step_floats (finger_rl/sim/dynamics.py) written again: the same operations in
// the same order, on the same model, through pinocchio::aba from the same wheel (its explicit
// instantiation in libpinocchio_default; pin.aba runs its own instantiation of the same
// template). So it gives the Python step's numbers bit for bit here: native_step.library()
// checks the ABA when it loads, and tests/sim/test_native_step.py the whole step.
#include <new>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/multibody.hpp>

namespace {

typedef Eigen::Ref<const Eigen::VectorXd> Arg;  // the argument type of the library's instantiation

struct Chain {
  pinocchio::Model model;
  pinocchio::Data data;
  Eigen::VectorXd q, v, tau;  // the ABA arguments, as the Python step's three preallocated arrays
  double sqrt_s = 1.0, inv_s4 = 1.0, h = 0.0;
  int substeps = 0;
  bool passive = false;
  double b[3] = {0, 0, 0}, c[3] = {0, 0, 0}, rest[3] = {0, 0, 0};
};

// ABA on the arguments as they are
inline const Eigen::VectorXd& aba(Chain& k) {
  return pinocchio::aba(k.model, k.data, Arg(k.q), Arg(k.v), Arg(k.tau), pinocchio::Convention::WORLD);
}

// q, v are already in the arguments; with the passive joints, the torque is drive - b v - c (q - rest)
inline const Eigen::VectorXd& accel(Chain& k, const double* drive) {
  if (k.passive)
    for (int i = 0; i < 3; ++i) k.tau[i] = drive[i] - k.b[i] * k.v[i] - k.c[i] * (k.q[i] - k.rest[i]);
  return aba(k);
}

}  // namespace

extern "C" {

// A chain of 3 revolute-Z joints, each the child of the one before, with zero inertias until
// finger_step_load. Returns 0 if it cannot allocate.
void* finger_step_new() {
  Chain* k = new (std::nothrow) Chain();
  if (k == nullptr) return nullptr;
  try {  // nothing may throw across extern "C"
    for (int j = 0; j < 3; ++j)
      k->model.addJoint(j, pinocchio::JointModelRZ(), pinocchio::SE3::Identity(), "joint" + std::to_string(j + 1));
    k->data = pinocchio::Data(k->model);
    k->q.setZero(3);
    k->v.setZero(3);
    k->tau.setZero(3);
  } catch (...) {
    delete k;
    return nullptr;
  }
  return k;
}

// The model's numbers, copied from the Python model. Per joint: placement = R (row-major 3x3)
// then p (12 numbers), inertia = mass, lever (3), inertia about the centre of mass (row-major
// 3x3) (13 numbers); then armature (3) and gravity = linear (3), angular (3): 84 numbers.
void finger_step_load(void* chain, const double* x) {
  pinocchio::Model& m = static_cast<Chain*>(chain)->model;
  for (int j = 0; j < 3; ++j) {
    const double* p = x + 12 * j;
    Eigen::Matrix3d R;
    R << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
    m.jointPlacements[j + 1] = pinocchio::SE3(R, Eigen::Vector3d(p[9], p[10], p[11]));
    const double* y = x + 36 + 13 * j;
    Eigen::Matrix3d I;
    I << y[4], y[5], y[6], y[7], y[8], y[9], y[10], y[11], y[12];
    m.inertias[j + 1] = pinocchio::Inertia(y[0], Eigen::Vector3d(y[1], y[2], y[3]), I);
  }
  for (int i = 0; i < 3; ++i) m.armature[i] = x[75 + i];
  m.gravity.linear(Eigen::Vector3d(x[78], x[79], x[80]));
  m.gravity.angular(Eigen::Vector3d(x[81], x[82], x[83]));
}

void finger_step_free(void* chain) { delete static_cast<Chain*>(chain); }

// One ABA, as pin.aba(model, data, q, v, tau, WORLD): x = q (3), v (3), tau (3); out = qdd (3).
// native_step.library() compares it with pin.aba when it loads the library.
void finger_step_aba(void* chain, const double* x, double* out) {
  Chain& k = *static_cast<Chain*>(chain);
  for (int i = 0; i < 3; ++i) k.q[i] = x[i], k.v[i] = x[3 + i], k.tau[i] = x[6 + i];
  const Eigen::VectorXd& a = aba(k);
  for (int i = 0; i < 3; ++i) out[i] = a[i];
}

// The constants of FingerDynamics._lean_constants: sqrt(s), 1/s^4, the substep in unit time,
// the substeps, and (passive != 0) the passive torque's b, c (unit time, / s^4) and rest angles.
void finger_step_constants(void* chain, double sqrt_s, double inv_s4, double h, int substeps, int passive,
                           const double* b, const double* c, const double* rest) {
  Chain& k = *static_cast<Chain*>(chain);
  k.sqrt_s = sqrt_s;
  k.inv_s4 = inv_s4;
  k.h = h;
  k.substeps = substeps;
  k.passive = passive != 0;
  for (int i = 0; i < 3; ++i) {
    k.b[i] = b[i];
    k.c[i] = c[i];
    k.rest[i] = rest[i];
  }
}

// One control step. x: q (3), v (3) and the torque tau (3, N m) in; the new q and v out in x[0..5].
void finger_step(void* chain, double* x) {
  Chain& k = *static_cast<Chain*>(chain);
  const double s = k.sqrt_s, h = k.h, half = 0.5 * h, sixth = h / 6.0;
  const double d[3] = {x[6] * k.inv_s4, x[7] * k.inv_s4, x[8] * k.inv_s4};
  for (int i = 0; i < 3; ++i) k.tau[i] = d[i];
  double q[3] = {x[0], x[1], x[2]};
  double v[3] = {s * x[3], s * x[4], s * x[5]};  // unit time: v' = sqrt(s) v
  double a[3], b[3], c[3], e[3], V[3], U[3], T[3];
  for (int n = 0; n < k.substeps; ++n) {
    for (int i = 0; i < 3; ++i) k.q[i] = q[i], k.v[i] = v[i];
    const Eigen::VectorXd& r1 = accel(k, d);
    for (int i = 0; i < 3; ++i) a[i] = r1[i];
    for (int i = 0; i < 3; ++i) k.q[i] = q[i] + half * v[i], k.v[i] = V[i] = v[i] + half * a[i];
    const Eigen::VectorXd& r2 = accel(k, d);
    for (int i = 0; i < 3; ++i) b[i] = r2[i];
    for (int i = 0; i < 3; ++i) k.q[i] = q[i] + half * V[i], k.v[i] = U[i] = v[i] + half * b[i];
    const Eigen::VectorXd& r3 = accel(k, d);
    for (int i = 0; i < 3; ++i) c[i] = r3[i];
    for (int i = 0; i < 3; ++i) k.q[i] = q[i] + h * U[i], k.v[i] = T[i] = v[i] + h * c[i];
    const Eigen::VectorXd& r4 = accel(k, d);
    for (int i = 0; i < 3; ++i) e[i] = r4[i];
    for (int i = 0; i < 3; ++i) {
      q[i] = q[i] + sixth * (v[i] + 2.0 * (V[i] + U[i]) + T[i]);
      v[i] = v[i] + sixth * (a[i] + 2.0 * (b[i] + c[i]) + e[i]);
    }
  }
  for (int i = 0; i < 3; ++i) x[i] = q[i], x[3 + i] = v[i] / s;
}

// N fingers' control steps, as N calls of finger_step (BatchedDynamics.step): finger i steps on
// chains[i] (fingers of one model share a chain) with its own constants, k = sqrt(s), 1/s^4 and
// the substep (n x 3), bc = the passive torque's b and c (n x 6; used where passive != 0), in
// place on x = q, v, tau (n x 9) as finger_step's.
void finger_step_batch(void* const* chains, int n, int substeps, int passive, const double* k, const double* bc,
                       const double* rest, double* x) {
  for (int f = 0; f < n; ++f) {
    finger_step_constants(chains[f], k[3 * f], k[3 * f + 1], k[3 * f + 2], substeps, passive, bc + 6 * f, bc + 6 * f + 3, rest);
    finger_step(chains[f], x + 9 * f);
  }
}

}  // extern "C"
