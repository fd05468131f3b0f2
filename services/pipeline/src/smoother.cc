// Stage 2, "smooth": the forward EKF, the RTS backward pass and the track table (model and
// contracts in smoother.h).
#include "pipeline/smoother.h"

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace erz::pipeline {

namespace {

using Vec2 = Eigen::Vector2d;

// Extra prior spread when the first fix or heading is carried back to the first sample by dead
// reckoning: the fraction of the dead-reckoned turn and distance that slip, gain and latency
// errors make uncertain.
constexpr double kDeadReckonTurnFrac = 0.3;
constexpr double kDeadReckonDistFrac = 0.3;

// sinc(h) = sin(h) / h and its derivative. Below |h| = 0.2 (|omega| < 4 rad/s over a 10 Hz step:
// nearly every step) by their Taylor series, which spares a sin and a cos and the cancellation in
// (h cos h - sin h) / h^2; the first terms left out, h^12 / 13! and 14 h^13 / 15!, are below
// 1e-18 of the values there.
struct SincValue {
  double value, derivative;
};
SincValue Sinc(double h) {
  if (std::abs(h) < 0.2) {
    const double h2 = h * h;
    const double value =
        1.0 +
        h2 * (-1.0 / 6 +
              h2 * (1.0 / 120 + h2 * (-1.0 / 5040 + h2 * (1.0 / 362880 + h2 * (-1.0 / 39916800)))));
    const double derivative =
        h * (-1.0 / 3 +
             h2 * (1.0 / 30 +
                   h2 * (-1.0 / 840 +
                         h2 * (1.0 / 45360 + h2 * (-1.0 / 3991680 + h2 * (1.0 / 518918400))))));
    return {value, derivative};
  }
  const double s = std::sin(h), c = std::cos(h);
  return {s / h, (h * c - s) / (h * h)};
}

double CleanCommand(double c) { return std::isfinite(c) ? std::clamp(c, -1.0, 1.0) : 0.0; }

// WrapAngle, with the common case of an angle already in (-pi, pi] returned as it is (what
// std::remainder gives it, bit for bit) without the call, which costs as much as a scalar
// update's arithmetic.
double Wrap(double a_rad) { return a_rad > -kPi && a_rad <= kPi ? a_rad : WrapAngle(a_rad); }

// Small dense kernels on the column-major 8x8 storage, A(i, j) = a[i + 8 j]. Not Eigen
// expressions: an unoptimized build (Debug, the sanitizer CI) runs Eigen's expression templates
// 5-50x slower. The inner loops run down contiguous columns, as Pairs of entries (below), so
// they are vector code in every build. Covariances are kept exactly symmetric without averaging
// the two triangles: a kernel that makes one computes one triangle and mirrors it, or computes
// entries that equal their mirrors by construction (P - g g').
constexpr int kN = kStateDim;

// Two doubles in one SSE2 (or NEON) register, a GCC vector extension: arithmetic is element-wise
// (each element rounds as the scalar operation would) and a scalar operand is broadcast. Written
// out rather than left to the auto-vectorizer, which compiled these loops into shuffles and
// scalar stores that stall the vector loads after them. May alias doubles, aligned like one, so
// any column of any double array can be read as kPairs Pairs.
typedef double Pair __attribute__((vector_size(16), aligned(8), may_alias));
constexpr int kPairs = kN / 2;

Pair* Col(double* a, int j) { return reinterpret_cast<Pair*>(a + kN * j); }
const Pair* Col(const double* a, int j) { return reinterpret_cast<const Pair*>(a + kN * j); }

// Copies the lower triangle of A onto its upper triangle.
void MirrorLower(double* a) {
  for (int j = 1; j < kN; ++j) {
    for (int i = 0; i < j; ++i) a[i + kN * j] = a[j + kN * i];
  }
}

// Copies the upper triangle of A onto its lower triangle.
void MirrorUpper(double* a) {
  for (int j = 1; j < kN; ++j) {
    for (int i = 0; i < j; ++i) a[j + kN * i] = a[i + kN * j];
  }
}

// The entries of a process Jacobian that differ from the identity (ProcessStep sets no others):
// 11 numbers instead of 64, so the RTS pass keeps one per step cheaply. F is upper triangular:
// only the rows of x, y and theta have entries off the diagonal, in the columns of theta, v and
// omega.
struct StepJacobian {
  double x_th = 0, x_v = 0, x_w = 0, y_th = 0, y_v = 0, y_w = 0, th_w = 0;
  double v_v = 1, w_w = 1, be = 1, bn = 1;

  StepJacobian() = default;
  explicit StepJacobian(const StateCov& F)
      : x_th(F(kX, kTheta)),
        x_v(F(kX, kV)),
        x_w(F(kX, kOmega)),
        y_th(F(kY, kTheta)),
        y_v(F(kY, kV)),
        y_w(F(kY, kOmega)),
        th_w(F(kTheta, kOmega)),
        v_v(F(kV, kV)),
        w_w(F(kOmega, kOmega)),
        be(F(kGpsBiasE, kGpsBiasE)),
        bn(F(kGpsBiasN, kGpsBiasN)) {}

  StateCov Matrix() const {
    StateCov F = StateCov::Identity();
    F(kX, kTheta) = x_th;
    F(kX, kV) = x_v;
    F(kX, kOmega) = x_w;
    F(kY, kTheta) = y_th;
    F(kY, kV) = y_v;
    F(kY, kOmega) = y_w;
    F(kTheta, kOmega) = th_w;
    F(kV, kV) = v_v;
    F(kOmega, kOmega) = w_w;
    F(kGpsBiasE, kGpsBiasE) = be;
    F(kGpsBiasN, kGpsBiasN) = bn;
    return F;
  }
};

// out = A F' (out distinct from A) by column operations: column c of out is sum_j A(:, j) F(c, j),
// 11 multiplications and 7 additions per row instead of 64 and 56.
void RightMultiplyJacobianTransposed(const StateCov& A, const StepJacobian& F, StateCov& out) {
  const double* a = A.data();
  double* o = out.data();
  const Pair *a_x = Col(a, kX), *a_y = Col(a, kY), *a_th = Col(a, kTheta), *a_v = Col(a, kV),
             *a_w = Col(a, kOmega), *a_bc = Col(a, kCompassBias), *a_be = Col(a, kGpsBiasE),
             *a_bn = Col(a, kGpsBiasN);
  Pair *o_x = Col(o, kX), *o_y = Col(o, kY), *o_th = Col(o, kTheta), *o_v = Col(o, kV),
       *o_w = Col(o, kOmega), *o_bc = Col(o, kCompassBias), *o_be = Col(o, kGpsBiasE),
       *o_bn = Col(o, kGpsBiasN);
  for (int h = 0; h < kPairs; ++h) {
    o_x[h] = a_x[h] + (F.x_th * a_th[h] + F.x_v * a_v[h] + F.x_w * a_w[h]);
    o_y[h] = a_y[h] + (F.y_th * a_th[h] + F.y_v * a_v[h] + F.y_w * a_w[h]);
    o_th[h] = a_th[h] + F.th_w * a_w[h];
    o_v[h] = a_v[h] * F.v_v;
    o_w[h] = a_w[h] * F.w_w;
    o_bc[h] = a_bc[h];
    o_be[h] = a_be[h] * F.be;
    o_bn[h] = a_bn[h] * F.bn;
  }
}

// The prediction of one step, P_pred = F P F' + Q (Q diagonal, q its diagonal), for a symmetric
// P, and the product P F' it is made from. F (P F') is symmetric, so only its lower triangle is
// formed, by row operations down each column of P F' (rows x, y and theta are the only ones that
// combine entries, and only columns x, y and theta of the lower triangle reach them: 36
// multiplications instead of 88), then mirrored. P_pred may be P (P is not read after P F' is
// formed). The forward pass and the RTS pass both call this, so the RTS pass recomputes the
// forward pass's prediction bit for bit instead of storing it (512 bytes per sample less to
// write and read back), and gets P F' for its gain.
void Predict(const StepJacobian& F, const State& q, const StateCov& P, StateCov& PFt,
             StateCov& P_pred) {
  RightMultiplyJacobianTransposed(P, F, PFt);
  const double* b = PFt.data();
  double* o = P_pred.data();
  for (int c = 0; c < kN; ++c, b += kN, o += kN) {  // rows c..7 of column c
    const double th = b[kTheta], v = b[kV], w = b[kOmega];
    if (c <= kX) o[kX] = b[kX] + (F.x_th * th + F.x_v * v + F.x_w * w);
    if (c <= kY) o[kY] = b[kY] + (F.y_th * th + F.y_v * v + F.y_w * w);
    if (c <= kTheta) o[kTheta] = th + F.th_w * w;
    if (c <= kV) o[kV] = v * F.v_v;
    if (c <= kOmega) o[kOmega] = w * F.w_w;
    if (c <= kCompassBias) o[kCompassBias] = b[kCompassBias];
    if (c <= kGpsBiasE) o[kGpsBiasE] = b[kGpsBiasE] * F.be;
    o[kGpsBiasN] = b[kGpsBiasN] * F.bn;
  }
  double* p = P_pred.data();
  for (int i = 0; i < kN; ++i) p[i + kN * i] += q[i];
  MirrorLower(p);
}

// Whether state j is pinned in A: its row and column exactly 0 (the paper variant's biases).
bool Pinned(const double* a, int j) {
  for (int i = 0; i < kN; ++i) {
    if (a[i + kN * j] != 0.0 || a[j + kN * i] != 0.0) return false;
  }
  return true;
}

// The RTS gains' factors, A = L D L' (L unit lower triangular, D diagonal), are computed kLanes
// steps at a time: each is a chain of dependent divisions and substitutions that leaves the
// processor waiting, and kLanes independent ones run side by side. Every matrix entry is an
// Eigen::Array of kLanes values, one per system, so each operation of the plain one-system
// algorithm runs on all of them as one vector operation; within a lane the operations and their
// order are the plain algorithm's. L D L' rather than Cholesky's L L': the same pivots without a
// square root in the chain. The solves that use the factors (SolveRight) are vectorized down the
// columns instead, one system at a time.
constexpr int kLanes = 4;
using Lanes = Eigen::Array<double, kLanes, 1>;

// kLanes factors: L's strict lower triangle (column-major, the rest unset) and the reciprocals
// of D's diagonal; lane m holds system m.
struct LaneFactors {
  Lanes l[kN * kN];
  Lanes inv_d[kN];
};

// Factors kLanes symmetric matrices A[m] = L D L' (only their lower triangles are read). A state
// whose row and column of A are exactly 0 (pinned, known exactly) is left out: its column of L
// and its inv_d are 0, so that SolveRight gives the pseudo-inverse solution (what the RTS gain of
// a filter without that state is). ok[m] is false, with lane m of out unspecified, where the rest
// of A[m] is not numerically positive definite (a pivot not above 1e-300).
void FactorLanes(const StateCov* const A[kLanes], LaneFactors& out, bool ok[kLanes]) {
  Lanes a[kN * kN];  // lower triangle
  for (int m = 0; m < kLanes; ++m) {
    ok[m] = true;
    const double* am = A[m]->data();
    for (int j = 0; j < kN; ++j) {
      for (int i = j; i < kN; ++i) a[i + kN * j][m] = am[i + kN * j];
    }
  }
  Lanes* l = out.l;
  Lanes d[kN];
  for (int j = 0; j < kN; ++j) {
    Lanes ld[kN];  // L(j, k) D(k, k)
    Lanes pivot = a[j + kN * j];
    for (int k = 0; k < j; ++k) {
      ld[k] = l[j + kN * k] * d[k];
      pivot -= l[j + kN * k] * ld[k];
    }
    d[j] = pivot;
    Lanes& inv_d = out.inv_d[j];
    inv_d = pivot.inverse();
    for (int m = 0; m < kLanes; ++m) {
      if (pivot[m] == 0.0 && Pinned(A[m]->data(), j)) {
        // Column j of L is 0: column j of the solution is 0, and no other sees it.
        inv_d[m] = 0.0;
      } else if (!(pivot[m] > 1e-300)) {
        ok[m] = false;
        inv_d[m] = 0.0;  // keeps the lane finite; its result is unused
      }
    }
    for (int i = j + 1; i < kN; ++i) {
      Lanes v = a[i + kN * j];
      for (int k = 0; k < j; ++k) v -= l[i + kN * k] * ld[k];
      l[i + kN * j] = v * inv_d;
    }
  }
}

// Solves X A = B for X in place of B, with A = L D L' in lane m of f (FactorLanes): first
// Y L' = B, then X L = Y D^-1, each a sweep over the columns of B (L's unit diagonal needs no
// division).
void SolveRight(const LaneFactors& f, int m, StateCov& B) {
  const Lanes* l = f.l;
  double* b = B.data();
  Pair acc[kPairs];  // the column being solved
  // Y L' = B: Y(:, c) = B(:, c) - sum_k<c Y(:, k) L(c, k).
  for (int c = 1; c < kN; ++c) {
    Pair* b_c = Col(b, c);
    for (int h = 0; h < kPairs; ++h) acc[h] = b_c[h];
    for (int k = 0; k < c; ++k) {
      const Pair* b_k = Col(b, k);
      const double l_ck = l[c + kN * k][m];
      for (int h = 0; h < kPairs; ++h) acc[h] -= b_k[h] * l_ck;
    }
    for (int h = 0; h < kPairs; ++h) b_c[h] = acc[h];
  }
  // X L = Y D^-1: X(:, c) = Y(:, c) / D(c) - sum_k>c X(:, k) L(k, c).
  for (int c = kN - 1; c >= 0; --c) {
    Pair* b_c = Col(b, c);
    const double inv_d = f.inv_d[c][m];
    for (int h = 0; h < kPairs; ++h) acc[h] = b_c[h] * inv_d;
    for (int k = c + 1; k < kN; ++k) {
      const Pair* b_k = Col(b, k);
      const double l_kc = l[k + kN * c][m];
      for (int h = 0; h < kPairs; ++h) acc[h] -= b_k[h] * l_kc;
    }
    for (int h = 0; h < kPairs; ++h) b_c[h] = acc[h];
  }
}

// P += C D C' with D = S - P_pred (S, P_pred and P symmetric): E = C D (512 multiply-adds), then
// the upper triangle of E C' (288, not 512; by Pairs, 320), mirrored.
void AddSandwich(const StateCov& C, const StateCov& S, const StateCov& P_pred, StateCov& P) {
  const double* c = C.data();
  const double *s = S.data(), *p_pred = P_pred.data();
  Pair e[kN * kPairs];            // column-major like the others
  for (int j = 0; j < kN; ++j) {  // E(:, j) = sum_k C(:, k) D(k, j)
    Pair* e_j = e + kPairs * j;
    const Pair* c_0 = Col(c, 0);
    const double d_0j = s[kN * j] - p_pred[kN * j];
    for (int h = 0; h < kPairs; ++h) e_j[h] = c_0[h] * d_0j;
    for (int k = 1; k < kN; ++k) {
      const Pair* c_k = Col(c, k);
      const double d_kj = s[k + kN * j] - p_pred[k + kN * j];
      for (int h = 0; h < kPairs; ++h) e_j[h] += c_k[h] * d_kj;
    }
  }
  double* p = P.data();
  for (int j = 0; j < kN; ++j) {  // rows 0..j of (E C')(:, j) = sum_k E(:, k) C(j, k)
    const int pairs = j / 2 + 1;  // row j + 1 too where j is even; the mirror overwrites it
    Pair acc[kPairs];
    for (int h = 0; h < pairs; ++h) acc[h] = e[h] * c[j];
    for (int k = 1; k < kN; ++k) {
      const Pair* e_k = e + kPairs * k;
      const double c_jk = c[j + kN * k];
      for (int h = 0; h < pairs; ++h) acc[h] += e_k[h] * c_jk;
    }
    Pair* p_j = Col(p, j);
    for (int h = 0; h < pairs; ++h) p_j[h] += acc[h];
  }
  MirrorUpper(p);
}

// A scalar measurement z = x[i] (+ x[j] when j >= 0) + noise of variance r, applied with
// residual y = z - h(x). With P h' (a contiguous column of the symmetric P, or the sum of two)
// and s = h P h' + r, the gain is k = P h' / s and P <- P - (P h')(P h')' / s, applied as
// P - g g' with g = P h' / sqrt(s): one multiplication and subtraction per entry, and every entry
// g_a g_b equals its mirror's, so P stays exactly symmetric. That is the Joseph form's result for
// this (optimal) gain: (I - k h) P (I - k h)' + r k k' = P - (P h')(P h')' / s exactly, and the
// Joseph form's extra terms only ever held rounding; P - g g' is positive semi-definite for a
// positive semi-definite P and r > 0. Sequential scalar updates equal the joint update here:
// every measurement is linear in x and its noise components are independent. Returns false
// (x, P untouched) when the innovation variance is not positive.
bool ScalarUpdate(State& x, StateCov& P, int i, int j, double y, double r) {
  double* p = P.data();
  const double *p_i = p + kN * i, *p_j = p + kN * (j >= 0 ? j : i);
  const double s = (j >= 0 ? (p_i[i] + p_j[i]) + (p_i[j] + p_j[j]) : p_i[i]) + r;  // h P h' + r
  if (!(s > 0) || !std::isfinite(s)) return false;
  const double inv_root = 1.0 / std::sqrt(s);
  Pair g[kPairs];  // P h' / sqrt(s)
  const Pair *c_i = Col(p, i), *c_j = Col(p, j >= 0 ? j : i);
  if (j >= 0) {
    for (int h = 0; h < kPairs; ++h) g[h] = (c_i[h] + c_j[h]) * inv_root;
  } else {
    for (int h = 0; h < kPairs; ++h) g[h] = c_i[h] * inv_root;
  }
  const double y_scaled = y * inv_root;  // k y = g y / sqrt(s)
  Pair* x_pairs = reinterpret_cast<Pair*>(x.data());
  for (int h = 0; h < kPairs; ++h) x_pairs[h] += g[h] * y_scaled;
  x[kTheta] = Wrap(x[kTheta]);
  const double* g_entries = reinterpret_cast<const double*>(g);
  for (int b = 0; b < kN; ++b) {
    Pair* p_b = Col(p, b);
    const double g_b = g_entries[b];
    for (int h = 0; h < kPairs; ++h) p_b[h] -= g[h] * g_b;
  }
  return true;
}

// Innovation covariance of a measurement h x = x[i] + x[j] (j < 0: x[i] alone), row and column
// alike: h P h' and h1 P h2'.
double HPHt(const StateCov& P, int i1, int j1, int i2, int j2) {
  double s = P(i1, i2);
  if (j1 >= 0) s += P(j1, i2);
  if (j2 >= 0) s += P(i1, j2);
  if (j1 >= 0 && j2 >= 0) s += P(j1, j2);
  return s;
}

// A fix or heading reading placed on the grid.
struct Reading {
  int sample;
  double t_unix_s;
  bool is_gps;
  Vec2 value;  // GPS: east, north; heading: (heading_rad, unused)
};

// The grid sample nearest t, or -1 when none is within half a step.
int NearestSample(const std::vector<double>& t, double t_query) {
  if (!std::isfinite(t_query) || t.empty()) return -1;
  const auto it = std::lower_bound(t.begin(), t.end(), t_query);
  int best = -1;
  double best_gap = std::numeric_limits<double>::infinity();
  const auto consider = [&](std::ptrdiff_t i) {
    if (i < 0 || i >= static_cast<std::ptrdiff_t>(t.size())) return;
    const double gap = std::abs(t[static_cast<std::size_t>(i)] - t_query);
    if (gap < best_gap) best_gap = gap, best = static_cast<int>(i);
  };
  consider(it - t.begin() - 1);
  consider(it - t.begin());
  if (best < 0) return -1;
  // Within half of the grid step on either side of the sample (a one-sample grid: half of a
  // nominal 10 Hz step).
  const std::size_t b = static_cast<std::size_t>(best);
  double step = t.size() > 1 ? 0.0 : 0.1;
  if (b > 0) step = std::max(step, t[b] - t[b - 1]);
  if (b + 1 < t.size()) step = std::max(step, t[b + 1] - t[b]);
  return best_gap <= 0.5 * step + 1e-9 ? best : -1;
}

void ValidateSegment(const FilteredSegment& s) {
  const std::size_t n = s.t_unix_s.size();
  const auto check = [n](const std::vector<double>& v, const char* name) {
    if (v.size() != n) {
      throw std::invalid_argument(std::string("smoother: segment column '") + name + "' has " +
                                  std::to_string(v.size()) + " values, t_unix_s has " +
                                  std::to_string(n));
    }
  };
  check(s.linear, "linear");
  check(s.angular, "angular");
  check(s.wheel_v_mps, "wheel_v_mps");
  check(s.wheel_w_rps, "wheel_w_rps");
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(s.t_unix_s[i])) {
      throw std::invalid_argument("smoother: segment time " + std::to_string(i) + " is not finite");
    }
    if (i > 0 && !(s.t_unix_s[i] > s.t_unix_s[i - 1])) {
      throw std::invalid_argument("smoother: segment times do not strictly increase at sample " +
                                  std::to_string(i));
    }
  }
}

// The constants of a process step of dt_s: the factors of the lag toward the command and of the
// GPS bias decay, and the diagonal of the process noise. Made once per step length (a segment has
// a few: its times are unix seconds, so a 10 Hz step differs in its last bits), not once per step.
struct StepModel {
  double dt_s = 0, lag = 0, decay = 1;
  State q = State::Zero();

  StepModel() = default;
  StepModel(double dt, const SmootherParams& p)
      : dt_s(dt),
        lag(-std::expm1(-dt / p.tau_s)),
        decay(std::exp(-dt / p.gps_bias_tau_s)),
        q(internal::ProcessNoise(dt, p).diagonal()) {}
};

// The step models of the last few step lengths seen (a fixed array, no allocation).
class StepModels {
 public:
  explicit StepModels(const SmootherParams& p) : p_(p) {}
  const StepModel& For(double dt_s) {
    for (const StepModel& m : models_) {
      if (m.dt_s == dt_s) return m;
    }
    StepModel& m = models_[next_];
    next_ = (next_ + 1) % kSize;
    m = StepModel(dt_s, p_);
    return m;
  }

 private:
  static constexpr int kSize = 4;
  const SmootherParams& p_;
  StepModel models_[kSize];  // dt_s 0 (no step has it) until used
  int next_ = 0;
};

// One process-model step with the constants of `m`: the predicted mean (theta wrapped) and, when
// J is given, the Jacobian's entries (internal::ProcessStep's math).
State Step(const State& x, double linear, double angular, const StepModel& m,
           const SmootherParams& params, StepJacobian* J) {
  const double dt_s = m.dt_s;
  const double v = x[kV], w = x[kOmega], theta = x[kTheta];
  const double half = 0.5 * w * dt_s;
  const SincValue sinc = Sinc(half);
  const double d = v * dt_s * sinc.value;  // chord length
  const double c = std::cos(theta + half), s = std::sin(theta + half);
  const double u_v = linear * params.max_linear_mps, u_w = angular * params.max_angular_rps;

  State next = x;
  next[kX] += d * c;
  next[kY] += d * s;
  next[kTheta] = Wrap(theta + w * dt_s);
  next[kV] += m.lag * (u_v - v);
  next[kOmega] += m.lag * (u_w - w);
  next[kGpsBiasE] *= m.decay;
  next[kGpsBiasN] *= m.decay;

  if (J) {
    J->x_th = -d * s;
    J->y_th = d * c;
    const double dd_dv = dt_s * sinc.value;
    J->x_v = dd_dv * c;
    J->y_v = dd_dv * s;
    // d depends on omega through sinc(omega dt / 2), the direction through theta + omega dt / 2.
    const double dd_dw = v * dt_s * sinc.derivative * 0.5 * dt_s;
    J->x_w = dd_dw * c - d * s * 0.5 * dt_s;
    J->y_w = dd_dw * s + d * c * 0.5 * dt_s;
    J->th_w = dt_s;
    J->v_v = 1.0 - m.lag;
    J->w_w = 1.0 - m.lag;
    J->be = m.decay;
    J->bn = m.decay;
  }
  return next;
}

// What the RTS pass needs of the step k -> k+1 besides the filtered estimate at k (which the
// track holds): the predicted mean x_{k+1|k} and the Jacobian; 152 bytes.
struct ForwardStep {
  State x_pred;
  StepJacobian F;
};

// The RTS gain of one step and the prediction it inverts.
struct StepGain {
  StateCov C, P_pred;
};

// Everything the forward pass produces: the filtered track and, when asked for, steps[k] for
// every step k -> k+1.
struct ForwardPass {
  Track track;  // filtered estimates
  std::vector<ForwardStep> steps;
};

class Forward {
 public:
  Forward(const FilteredSegment& seg, const SmootherParams& p) : seg_(seg), p_(p) {}

  // With keep_steps, also what the RTS pass needs (ForwardPass::steps).
  ForwardPass Run(bool keep_steps);

 private:
  double UV(std::size_t k) const { return CleanCommand(seg_.linear[k]) * p_.max_linear_mps; }
  double UW(std::size_t k) const { return CleanCommand(seg_.angular[k]) * p_.max_angular_rps; }
  // Wheel speed where known, else the command (for dead reckoning).
  double DrV(std::size_t k) const {
    return std::isfinite(seg_.wheel_v_mps[k]) ? seg_.wheel_v_mps[k] : UV(k);
  }
  double DrW(std::size_t k) const {
    return std::isfinite(seg_.wheel_w_rps[k]) ? seg_.wheel_w_rps[k] : UW(k);
  }
  std::vector<Reading> PlaceReadings(SmootherStats& stats) const;
  void Initialize(const Reading& gps, const Reading& heading, State& x, StateCov& P) const;
  void ApplyWheel(std::size_t k, State& x, StateCov& P, SmootherStats& stats) const;
  void ApplyGps(const Reading& r, State& x, StateCov& P, SmootherStats& stats);
  void ApplyCompass(const Reading& r, State& x, StateCov& P, SmootherStats& stats);

  const FilteredSegment& seg_;
  const SmootherParams& p_;
  int gps_gated_run_ = 0, compass_gated_run_ = 0;
};

std::vector<Reading> Forward::PlaceReadings(SmootherStats& stats) const {
  std::vector<Reading> out;
  out.reserve(seg_.gps.size() + seg_.heading.size());
  for (const GpsFix& f : seg_.gps) {
    const int k = NearestSample(seg_.t_unix_s, f.t_unix_s);
    if (k < 0 || !std::isfinite(f.east_m) || !std::isfinite(f.north_m)) {
      ++stats.skipped;
      continue;
    }
    out.push_back({k, f.t_unix_s, true, {f.east_m, f.north_m}});
  }
  for (const HeadingReading& h : seg_.heading) {
    const int k = NearestSample(seg_.t_unix_s, h.t_unix_s);
    if (k < 0 || !std::isfinite(h.heading_rad)) {
      ++stats.skipped;
      continue;
    }
    out.push_back({k, h.t_unix_s, false, {Wrap(h.heading_rad), 0.0}});
  }
  // By sample, then time; stable so that equal times keep GPS before heading and input order.
  std::stable_sort(out.begin(), out.end(), [](const Reading& a, const Reading& b) {
    return a.sample != b.sample ? a.sample < b.sample : a.t_unix_s < b.t_unix_s;
  });
  return out;
}

void Forward::Initialize(const Reading& gps, const Reading& heading, State& x, StateCov& P) const {
  // Dead reckoning from the first sample to the later of the two readings, in the frame of the
  // first sample's pose (heading 0 there).
  const int last = std::max(gps.sample, heading.sample);
  double theta_rel = 0, turn = 0, path = 0;
  Pose2 rel;  // pose at sample k in the frame of sample 0
  double theta_at_heading = 0, turn_at_heading = 0;
  Pose2 rel_at_gps;
  double path_at_gps = 0;
  for (int k = 0;; ++k) {
    if (k == heading.sample) theta_at_heading = theta_rel, turn_at_heading = turn;
    if (k == gps.sample) rel_at_gps = rel, path_at_gps = path;
    if (k >= last) break;
    const std::size_t i = static_cast<std::size_t>(k);
    const double dt = seg_.t_unix_s[i + 1] - seg_.t_unix_s[i];
    const double v = DrV(i), w = DrW(i);
    rel = IntegrateUnicycle(rel, v, w, dt);
    theta_rel += w * dt;
    turn += std::abs(w) * dt;
    path += std::abs(v) * dt;
  }
  const double theta0 = Wrap(heading.value.x() - theta_at_heading);
  const Vec2 offset = Pose2{0, 0, theta0}.Apply(rel_at_gps.translation());
  const Vec2 p0 = gps.value - offset;

  x.setZero();
  x[kX] = p0.x();
  x[kY] = p0.y();
  x[kTheta] = theta0;

  P.setZero();
  const double var_theta =
      p_.prior_theta_rad * p_.prior_theta_rad + std::pow(kDeadReckonTurnFrac * turn_at_heading, 2);
  const double var_pos = p_.prior_pos_m * p_.prior_pos_m +
                         std::pow(kDeadReckonDistFrac * path_at_gps, 2) +
                         var_theta * offset.squaredNorm();
  // The paper variant pins the biases at 0: no prior spread, so no correlation either.
  const double var_cb =
      p_.estimate_biases ? p_.prior_compass_bias_rad * p_.prior_compass_bias_rad : 0.0;
  const double var_gb = p_.estimate_biases ? p_.gps_bias_sigma_m * p_.gps_bias_sigma_m : 0.0;
  P(kX, kX) = P(kY, kY) = var_pos;
  P(kTheta, kTheta) = var_theta;
  P(kV, kV) = p_.prior_v * p_.prior_v;
  P(kOmega, kOmega) = p_.prior_omega * p_.prior_omega;
  P(kCompassBias, kCompassBias) = var_cb;
  P(kGpsBiasE, kGpsBiasE) = P(kGpsBiasN, kGpsBiasN) = var_gb;
  // reading = state + bias: the state's error is minus the bias's (capped at the smaller
  // variance, the most a PSD 2x2 allows).
  P(kX, kGpsBiasE) = P(kGpsBiasE, kX) = -std::min(var_pos, var_gb);
  P(kY, kGpsBiasN) = P(kGpsBiasN, kY) = -std::min(var_pos, var_gb);
  P(kTheta, kCompassBias) = P(kCompassBias, kTheta) = -std::min(var_theta, var_cb);
}

void Forward::ApplyWheel(std::size_t k, State& x, StateCov& P, SmootherStats& stats) const {
  const double zv = seg_.wheel_v_mps[k], zw = seg_.wheel_w_rps[k];
  bool used = false;
  if (std::isfinite(zv)) {
    used |= ScalarUpdate(x, P, kV, -1, zv - x[kV], p_.sigma_wheel_v * p_.sigma_wheel_v);
  }
  if (std::isfinite(zw)) {
    used |= ScalarUpdate(x, P, kOmega, -1, zw - x[kOmega], p_.sigma_wheel_w * p_.sigma_wheel_w);
  }
  if (used) ++stats.wheel_used;
}

void Forward::ApplyGps(const Reading& reading, State& x, StateCov& P, SmootherStats& stats) {
  const double r = p_.sigma_gps_m * p_.sigma_gps_m;
  const auto residual = [&] {
    return Vec2(reading.value.x() - x[kX] - x[kGpsBiasE], reading.value.y() - x[kY] - x[kGpsBiasN]);
  };
  const Vec2 y = residual();
  Eigen::Matrix2d S;
  S(0, 0) = HPHt(P, kX, kGpsBiasE, kX, kGpsBiasE) + r;
  S(1, 1) = HPHt(P, kY, kGpsBiasN, kY, kGpsBiasN) + r;
  S(0, 1) = S(1, 0) = HPHt(P, kX, kGpsBiasE, kY, kGpsBiasN);
  const Eigen::LLT<Eigen::Matrix2d> llt(S);
  const double d2 =
      llt.info() == Eigen::Success ? y.dot(llt.solve(y)) : std::numeric_limits<double>::quiet_NaN();
  if (!std::isfinite(d2)) {
    ++stats.skipped;
    return;
  }
  if (d2 > p_.gate_chi2_gps) {
    ++gps_gated_run_;
    if (p_.gate_reset_after == 0 || gps_gated_run_ < p_.gate_reset_after) {
      ++stats.gps_gated;
      return;
    }
    // Lost track (or the world moved): make the position as uncertain as the residual says.
    P(kX, kX) += y.squaredNorm();
    P(kY, kY) += y.squaredNorm();
    ++stats.gps_resets;
  }
  // East, then north with the residual after the east update.
  ScalarUpdate(x, P, kX, kGpsBiasE, y.x(), r);
  ScalarUpdate(x, P, kY, kGpsBiasN, residual().y(), r);
  ++stats.gps_used;
  gps_gated_run_ = 0;
}

void Forward::ApplyCompass(const Reading& reading, State& x, StateCov& P, SmootherStats& stats) {
  const double r = p_.sigma_compass_rad * p_.sigma_compass_rad;
  const double y = Wrap(reading.value.x() - x[kTheta] - x[kCompassBias]);
  const double s = HPHt(P, kTheta, kCompassBias, kTheta, kCompassBias) + r;
  const double d2 = y * y / s;
  if (!std::isfinite(d2)) {
    ++stats.skipped;
    return;
  }
  if (d2 > p_.gate_chi2_compass) {
    ++compass_gated_run_;
    if (p_.gate_reset_after == 0 || compass_gated_run_ < p_.gate_reset_after) {
      ++stats.compass_gated;
      return;
    }
    P(kTheta, kTheta) += y * y;
    ++stats.compass_resets;
  }
  ScalarUpdate(x, P, kTheta, kCompassBias, y, r);
  ++stats.compass_used;
  compass_gated_run_ = 0;
}

ForwardPass Forward::Run(bool keep_steps) {
  ForwardPass out;
  SmootherStats& stats = out.track.stats;
  const std::vector<Reading> readings = PlaceReadings(stats);
  const auto first_gps =
      std::find_if(readings.begin(), readings.end(), [](const Reading& r) { return r.is_gps; });
  const auto first_heading =
      std::find_if(readings.begin(), readings.end(), [](const Reading& r) { return !r.is_gps; });
  if (first_gps == readings.end() || first_heading == readings.end()) return out;

  // Every buffer is sized once here; the loop below allocates nothing.
  const std::size_t n = seg_.t_unix_s.size();
  std::vector<TrackSample>& samples = out.track.samples;
  samples.reserve(n);
  if (keep_steps) out.steps.reserve(n > 0 ? n - 1 : 0);

  State x;
  StateCov P, PFt;
  Initialize(*first_gps, *first_heading, x, P);
  ++stats.gps_used;
  ++stats.compass_used;

  StepModels models(p_);
  std::size_t next = 0;
  for (std::size_t k = 0; k < n; ++k) {
    ApplyWheel(k, x, P, stats);
    for (; next < readings.size() && readings[next].sample == static_cast<int>(k); ++next) {
      const auto it = readings.begin() + static_cast<std::ptrdiff_t>(next);
      if (it == first_gps || it == first_heading) continue;  // consumed by the prior
      if (readings[next].is_gps) {
        ApplyGps(readings[next], x, P, stats);
      } else {
        ApplyCompass(readings[next], x, P, stats);
      }
    }
    samples.push_back(TrackSample{seg_.t_unix_s[k], x, P});
    if (k + 1 == n) break;

    const StepModel& model = models.For(seg_.t_unix_s[k + 1] - seg_.t_unix_s[k]);
    StepJacobian F;
    x = Step(x, CleanCommand(seg_.linear[k]), CleanCommand(seg_.angular[k]), model, p_, &F);
    if (keep_steps) out.steps.push_back(ForwardStep{x, F});
    Predict(F, model.q, P, PFt, P);
  }
  return out;
}

void RequirePositive(double v, const char* name) {
  if (!(v > 0) || std::isnan(v)) {
    throw std::invalid_argument(std::string("SmootherParams: ") + name + " must be > 0, got " +
                                std::to_string(v));
  }
}
void RequirePositiveFinite(double v, const char* name) {
  if (!std::isfinite(v) || !(v > 0)) {
    throw std::invalid_argument(std::string("SmootherParams: ") + name +
                                " must be finite and > 0, got " + std::to_string(v));
  }
}
void RequireNonNegativeFinite(double v, const char* name) {
  if (!std::isfinite(v) || v < 0) {
    throw std::invalid_argument(std::string("SmootherParams: ") + name +
                                " must be finite and >= 0, got " + std::to_string(v));
  }
}

}  // namespace

namespace internal {

State ProcessStep(const State& x, double linear, double angular, double dt_s,
                  const SmootherParams& params, StateCov* F) {
  StepJacobian J;
  const State next = Step(x, linear, angular, StepModel(dt_s, params), params, F ? &J : nullptr);
  if (F) *F = J.Matrix();
  return next;
}

StateCov PropagateCovariance(const StateCov& F, const StateCov& P) {
  StateCov PFt, FPFt;
  Predict(StepJacobian(F), State::Zero(), P, PFt, FPFt);
  return FPFt;
}

StateCov ProcessNoise(double dt_s, const SmootherParams& p) {
  State q;
  const double walk = p.sigma_pose_walk * p.sigma_pose_walk * dt_s;
  const double gps_bias =
      p.gps_bias_sigma_m * p.gps_bias_sigma_m * -std::expm1(-2.0 * dt_s / p.gps_bias_tau_s);
  q << walk, walk, 0.0, p.sigma_accel * p.sigma_accel * dt_s, p.sigma_alpha * p.sigma_alpha * dt_s,
      p.sigma_compass_bias_walk * p.sigma_compass_bias_walk * dt_s, gps_bias, gps_bias;
  if (!p.estimate_biases) q.tail<3>().setZero();  // pinned at 0 (the paper variant)
  return q.asDiagonal();
}

}  // namespace internal

SmootherParams SmootherParams::Paper() {
  SmootherParams p;
  p.estimate_biases = false;
  p.gate_chi2_gps = std::numeric_limits<double>::infinity();
  p.gate_chi2_compass = std::numeric_limits<double>::infinity();
  p.gate_reset_after = 0;
  return p;
}

void SmootherParams::Validate() const {
  RequirePositiveFinite(max_linear_mps, "max_linear_mps");
  RequirePositiveFinite(max_angular_rps, "max_angular_rps");
  RequirePositiveFinite(tau_s, "tau_s");
  RequireNonNegativeFinite(sigma_accel, "sigma_accel");
  RequireNonNegativeFinite(sigma_alpha, "sigma_alpha");
  RequireNonNegativeFinite(sigma_pose_walk, "sigma_pose_walk");
  RequireNonNegativeFinite(sigma_compass_bias_walk, "sigma_compass_bias_walk");
  RequirePositiveFinite(gps_bias_sigma_m, "gps_bias_sigma_m");
  RequirePositiveFinite(gps_bias_tau_s, "gps_bias_tau_s");
  RequirePositiveFinite(sigma_wheel_v, "sigma_wheel_v");
  RequirePositiveFinite(sigma_wheel_w, "sigma_wheel_w");
  RequirePositiveFinite(sigma_gps_m, "sigma_gps_m");
  RequirePositiveFinite(sigma_compass_rad, "sigma_compass_rad");
  RequirePositive(gate_chi2_gps, "gate_chi2_gps");
  RequirePositive(gate_chi2_compass, "gate_chi2_compass");
  if (gate_reset_after < 0) {
    throw std::invalid_argument("SmootherParams: gate_reset_after must be >= 0, got " +
                                std::to_string(gate_reset_after));
  }
  RequirePositiveFinite(prior_pos_m, "prior_pos_m");
  RequirePositiveFinite(prior_theta_rad, "prior_theta_rad");
  RequirePositiveFinite(prior_v, "prior_v");
  RequirePositiveFinite(prior_omega, "prior_omega");
  RequirePositiveFinite(prior_compass_bias_rad, "prior_compass_bias_rad");
}

nlohmann::json SmootherParams::ToJson() const {
  // JSON has no infinity: a disabled gate is written as null.
  const auto gate = [](double g) {
    return std::isfinite(g) ? nlohmann::json(g) : nlohmann::json(nullptr);
  };
  return {{"version", kVersion},
          {"max_linear_mps", max_linear_mps},
          {"max_angular_rps", max_angular_rps},
          {"tau_s", tau_s},
          {"sigma_accel", sigma_accel},
          {"sigma_alpha", sigma_alpha},
          {"sigma_pose_walk", sigma_pose_walk},
          {"sigma_compass_bias_walk", sigma_compass_bias_walk},
          {"gps_bias_sigma_m", gps_bias_sigma_m},
          {"gps_bias_tau_s", gps_bias_tau_s},
          {"sigma_wheel_v", sigma_wheel_v},
          {"sigma_wheel_w", sigma_wheel_w},
          {"sigma_gps_m", sigma_gps_m},
          {"sigma_compass_rad", sigma_compass_rad},
          {"gate_chi2_gps", gate(gate_chi2_gps)},
          {"gate_chi2_compass", gate(gate_chi2_compass)},
          {"gate_reset_after", gate_reset_after},
          {"prior_pos_m", prior_pos_m},
          {"prior_theta_rad", prior_theta_rad},
          {"prior_v", prior_v},
          {"prior_omega", prior_omega},
          {"prior_compass_bias_rad", prior_compass_bias_rad},
          {"estimate_biases", estimate_biases}};
}

nlohmann::json SmootherStats::ToJson() const {
  return {{"gps_used", gps_used},           {"gps_gated", gps_gated},
          {"gps_resets", gps_resets},       {"compass_used", compass_used},
          {"compass_gated", compass_gated}, {"compass_resets", compass_resets},
          {"wheel_used", wheel_used},       {"skipped", skipped}};
}

Track ForwardFilter(const FilteredSegment& segment, const SmootherParams& params) {
  params.Validate();
  ValidateSegment(segment);
  return Forward(segment, params).Run(false).track;
}

Track SmoothSegment(const FilteredSegment& segment, const SmootherParams& params) {
  params.Validate();
  ValidateSegment(segment);
  ForwardPass pass = Forward(segment, params).Run(true);
  std::vector<TrackSample>& s = pass.track.samples;
  const std::size_t n = s.size();
  if (n == 0) return std::move(pass.track);

  // RTS, in place (sample k still holds the filtered estimate when step k reads it):
  //   C_k = P_k|k F_k' P_k+1|k^-1, from a solve: C_k P_k+1|k = P_k|k F_k';
  //   x_k|N = x_k|k + C_k (x_k+1|N - x_k+1|k),  P_k|N = P_k|k + C_k (P_k+1|N - P_k+1|k) C_k'.
  // P_k+1|k is recomputed from P_k|k exactly as the forward pass computed it (Predict). The gain
  // of step k depends on the forward pass alone, not on the smoothed samples after k, so the
  // predictions of kLanes steps are factored together (FactorLanes), then those steps' gains
  // solved and the steps smoothed.
  StepModels models(params);
  StepGain gains[kLanes];
  const StateCov* P_preds[kLanes];
  for (int m = 0; m < kLanes; ++m) P_preds[m] = &gains[m].P_pred;
  LaneFactors factors;
  for (std::size_t end = n - 1; end > 0;) {  // steps end - 1, end - 2, ... still to smooth
    const int lanes = static_cast<int>(std::min<std::size_t>(kLanes, end));
    for (int m = 0; m < kLanes; ++m) {
      StepGain& g = gains[m];
      if (m < lanes) {  // C = P F' until SolveRight makes it the gain
        const std::size_t k = end - 1 - static_cast<std::size_t>(m);
        Predict(pass.steps[k].F, models.For(segment.t_unix_s[k + 1] - segment.t_unix_s[k]).q,
                s[k].P, g.C, g.P_pred);
      } else {  // an idle lane: any positive definite system
        g.P_pred.setIdentity();
      }
    }
    bool ok[kLanes];
    FactorLanes(P_preds, factors, ok);
    for (int m = 0; m < lanes; ++m) {
      const std::size_t k = end - 1 - static_cast<std::size_t>(m);
      StepGain& g = gains[m];
      if (ok[m]) {
        SolveRight(factors, m, g.C);
      } else {
        // Only a (numerically) singular prediction gets here; LDLT copes with semi-definite ones.
        const Eigen::LDLT<StateCov> ldlt(g.P_pred);
        const StateCov Ct = ldlt.solve(g.C.transpose());  // C' = P_pred^-1 (F P)
        g.C = Ct.transpose();
        if (ldlt.info() != Eigen::Success || !g.C.allFinite()) g.C.setZero();  // keep the filtered
      }
      State dx = s[k + 1].x - pass.steps[k].x_pred;
      dx[kTheta] = Wrap(dx[kTheta]);
      State& x = s[k].x;
      Pair* x_pairs = reinterpret_cast<Pair*>(x.data());
      for (int c = 0; c < kN; ++c) {
        const Pair* C_c = Col(g.C.data(), c);
        for (int h = 0; h < kPairs; ++h) x_pairs[h] += C_c[h] * dx[c];
      }
      x[kTheta] = Wrap(x[kTheta]);
      AddSandwich(g.C, s[k + 1].P, g.P_pred, s[k].P);
    }
    end -= static_cast<std::size_t>(lanes);
  }
  return std::move(pass.track);
}

namespace {

Table TrackTable(const std::vector<Track>& per_segment, const geo::LatLon& origin) {
  const geo::LocalFrame frame(origin);
  std::size_t rows = 0;
  for (const Track& t : per_segment) rows += t.samples.size();

  static const char* const kColumns[] = {"t",
                                         "segment",
                                         "x_m",
                                         "y_m",
                                         "heading_rad",
                                         "v_mps",
                                         "w_rps",
                                         "compass_bias_rad",
                                         "gps_bias_e_m",
                                         "gps_bias_n_m",
                                         "lat",
                                         "lon",
                                         "heading_cw_deg",
                                         "var_x",
                                         "cov_xy",
                                         "var_y",
                                         "cov_x_heading",
                                         "cov_y_heading",
                                         "var_heading",
                                         "var_v",
                                         "var_w",
                                         "var_compass_bias",
                                         "var_gps_bias_e",
                                         "var_gps_bias_n"};
  constexpr std::size_t kNumColumns = std::size(kColumns);
  std::vector<std::vector<double>> cols(kNumColumns);
  for (auto& c : cols) c.reserve(rows);

  for (std::size_t s = 0; s < per_segment.size(); ++s) {
    for (const TrackSample& sample : per_segment[s].samples) {
      const State& x = sample.x;
      const StateCov& P = sample.P;
      const geo::LatLon ll = frame.ToLatLon({x[kX], x[kY], 0.0});
      const double values[kNumColumns] = {sample.t_unix_s,
                                          static_cast<double>(s),
                                          x[kX],
                                          x[kY],
                                          x[kTheta],
                                          x[kV],
                                          x[kOmega],
                                          x[kCompassBias],
                                          x[kGpsBiasE],
                                          x[kGpsBiasN],
                                          ll.lat_deg,
                                          ll.lon_deg,
                                          geo::EnuRadToCompassDeg(x[kTheta]),
                                          P(kX, kX),
                                          P(kX, kY),
                                          P(kY, kY),
                                          P(kX, kTheta),
                                          P(kY, kTheta),
                                          P(kTheta, kTheta),
                                          P(kV, kV),
                                          P(kOmega, kOmega),
                                          P(kCompassBias, kCompassBias),
                                          P(kGpsBiasE, kGpsBiasE),
                                          P(kGpsBiasN, kGpsBiasN)};
      for (std::size_t c = 0; c < kNumColumns; ++c) cols[c].push_back(values[c]);
    }
  }

  Table track;
  // Add() may move earlier columns, so each reference is used at once.
  for (std::size_t c = 0; c < kNumColumns; ++c) track.Add(kColumns[c]) = std::move(cols[c]);
  return track;
}

}  // namespace

Tables EncodeTrack(const std::vector<Track>& per_segment, const geo::LatLon& origin) {
  Tables tables;
  tables["track"] = TrackTable(per_segment, origin);
  Table& origin_table = tables["origin"];
  origin_table.Add("lat") = {origin.lat_deg};
  origin_table.Add("lon") = {origin.lon_deg};
  return tables;
}

void EncodePaperTrack(const std::vector<Track>& per_segment, const geo::LatLon& origin,
                      Tables& tables) {
  tables[kPaperTrackTable] = TrackTable(per_segment, origin);
}

std::vector<TrackPoint> DecodeTrackPoints(const Tables& tables, const std::string& table_name) {
  const auto it = tables.find(table_name);
  if (it == tables.end()) throw std::invalid_argument("track: no table '" + table_name + "'");
  const Table& table = it->second;
  table.Validate();
  const std::vector<double>& t = table.Col("t");
  const std::vector<double>& segment = table.Col("segment");
  const std::vector<double>& x = table.Col("x_m");
  const std::vector<double>& y = table.Col("y_m");
  const std::vector<double>& heading = table.Col("heading_rad");
  const std::vector<double>& v = table.Col("v_mps");
  const std::vector<double>& w = table.Col("w_rps");
  const std::size_t n = t.size();
  std::vector<TrackPoint> points;
  points.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    const auto bad = [i](const std::string& why) {
      return std::invalid_argument("track: row " + std::to_string(i) + ": " + why);
    };
    for (const auto* col : {&t, &segment, &x, &y, &heading, &v, &w}) {
      if (!std::isfinite((*col)[i])) throw bad("a value is not finite");
    }
    if (segment[i] < 0 || segment[i] != std::floor(segment[i]) || segment[i] > 1e9) {
      throw bad("segment " + std::to_string(segment[i]) + " is not a non-negative integer");
    }
    TrackPoint p;
    p.t_unix_s = t[i];
    p.segment = static_cast<int>(segment[i]);
    p.pose = {x[i], y[i], WrapAngle(heading[i])};
    p.v_mps = v[i];
    p.w_rps = w[i];
    if (!points.empty() && points.back().segment == p.segment &&
        !(p.t_unix_s > points.back().t_unix_s)) {
      throw bad("time does not increase within segment " + std::to_string(p.segment));
    }
    points.push_back(p);
  }
  return points;
}

}  // namespace erz::pipeline
