// The fused step of rl_vs_aqc/evaluation/fused.py (its `_step`, the specification), for plants with
// two states and one input, run over the whole horizon one block of plants at a time: a block's
// state and scratch stay in the core's cache for all H steps, so memory is touched once a run,
// not once a step. Every operation is the one `_step` makes, in the same order and in double
// precision, compiled without floating-point contraction (-ffp-contract=off); log and exp are the
// MKL VML calls ATen makes for torch.log/torch.exp (vmdLn/vmdExp, high accuracy, no FTZ/DAZ), and
// the norm is ATen's vector_norm of two components, sqrt(fma(x2, x2, x1 * x1)). The records are
// therefore those of the TorchRL env path, bit for bit (tests/test_fused.py).
#include <cmath>
#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

extern "C" void vmdLn(int n, const double* a, double* r, long long mode);
extern "C" void vmdExp(int n, const double* a, double* r, long long mode);

namespace {

constexpr long long VML_MODE = 0x2 | 0x100 | 0x140000;  // VML_HA | VML_ERRMODE_IGNORE | VML_FTZDAZ_OFF
constexpr uint64_t GOLDEN = 0x9E3779B97F4A7C15ULL, MIX1 = 0xBF58476D1CE4E5B9ULL, MIX2 = 0x94D049BB133111EBULL;
constexpr double INF = std::numeric_limits<double>::infinity();
constexpr double BIG = std::numeric_limits<double>::max();

inline double uniform(int64_t key, int64_t counter) {  // random_streams.uniform
  uint64_t z = static_cast<uint64_t>(key) + static_cast<uint64_t>(counter) * GOLDEN;
  z = (z ^ (z >> 30)) * MIX1;
  z = (z ^ (z >> 27)) * MIX2;
  z ^= z >> 31;
  return static_cast<double>(static_cast<int64_t>(z >> 11)) * 0x1p-53;
}

inline double clean(double v) {  // torch.nan_to_num(v, nan=inf): NaN → inf, ±inf → ±max
  return std::isnan(v) ? INF : (v == INF ? BIG : (v == -INF ? -BIG : v));
}

inline double maximum(double a, double b) {  // torch.maximum: NaN propagates, a on ties
  return std::isnan(a) || std::isnan(b) ? std::numeric_limits<double>::quiet_NaN() : (b > a ? b : a);
}

// The problem's shared numbers, passed by value to each stage (a copy no array can alias).
struct Shared {
  double As00, As01, As10, As11, B0, B1, P00, P01, P10, P11, K00, K01, R00, R01, R10, R11;
  double A00, A01, A10, A11, qB0, qB1, L, one_gamma, stay_bad, burst_len, x_div, tol;
  int64_t n_levels, fixed_level, tail_from;
  bool fixed, ge, quant;
};

// Each stage runs over the n plants of a block; its arrays are restrict parameters, the form in
// which the compiler vectorizes a loop across plants.

// The policy (AQCPolicy): K(k) by eq:gain_update, K x and δ_max from λ of eq:sector_condition.
void policy(int64_t n, Shared c, double on_prev, const double* __restrict__ ack, const double* __restrict__ x0,
            const double* __restrict__ x1, const double* __restrict__ xp0, const double* __restrict__ xp1,
            const double* __restrict__ qs, double* __restrict__ K0, double* __restrict__ K1,
            double* __restrict__ Kx, double* __restrict__ dmax) {
  for (int64_t i = 0; i < n; ++i) {
    const double eta_prev = ack[i] * on_prev;
    const double err0 = (x0[i] - (c.As00 * xp0[i] + c.As01 * xp1[i])) - c.B0 * qs[i];
    const double err1 = (x1[i] - (c.As10 * xp0[i] + c.As11 * xp1[i])) - c.B1 * qs[i];
    const double xP0 = xp0[i] * c.P00 + xp1[i] * c.P10, xP1 = xp0[i] * c.P01 + xp1[i] * c.P11;
    const double scale = eta_prev / (1.0 + (xP0 * xp0[i] + xP1 * xp1[i]));
    const double w = c.qB0 * err0 + c.qB1 * err1;
    const double K0n = K0[i] - scale * (w * xp0[i]), K1n = K1[i] - scale * (w * xp1[i]);
    K0[i] = K0n;
    K1[i] = K1n;
    Kx[i] = K0n * x0[i] + K1n * x1[i];
    const double LK0 = c.L * K0n, LK1 = c.L * K1n;
    const double KR0 = LK0 * c.R00 + LK1 * c.R10, KR1 = LK0 * c.R01 + LK1 * c.R11;
    double lam = (KR0 * K0n + KR1 * K1n) * c.L;
    lam = lam < 0.0 ? 0.0 : lam;  // clamp_min: NaN and -0 kept
    dmax[i] = std::sqrt(c.one_gamma / (2.0 * lam));
  }
}

// The number of levels with δ ≤ δ_max (the quantizer's _choose).
void count_levels(int64_t n, int64_t n_levels, const double* __restrict__ delta_up, const double* __restrict__ dmax,
                  int64_t* __restrict__ count) {
  for (int64_t i = 0; i < n; ++i) count[i] = 0;
  for (int64_t l = 0; l < n_levels; ++l) {
    const double d = delta_up[l];
    for (int64_t i = 0; i < n; ++i) count[i] += d <= dmax[i];
  }
}

// The level and the command (eq:adaptive_control), the channel's draw, and the control the env applies.
void command(int64_t n, Shared c, int64_t k, bool on, const int64_t* __restrict__ count,
             const double* __restrict__ Kx, const double* __restrict__ div, const int64_t* __restrict__ keys,
             const double* __restrict__ p_bar, const double* __restrict__ m2_tab, const double* __restrict__ lr_tab,
             double* __restrict__ bad, double* __restrict__ eta, double* __restrict__ u, double* __restrict__ m2,
             int64_t* __restrict__ viol, double* __restrict__ safe, double* __restrict__ lrho) {
  for (int64_t i = 0; i < n; ++i) {
    const int64_t chosen = c.n_levels - (count[i] < 1 ? 1 : count[i]);
    const bool violation = (count[i] == 0) | (c.fixed & (chosen > c.fixed_level));
    const int64_t idx = c.fixed ? c.fixed_level : chosen;  // a level: count is 0 without the quantizer
    const double m2q = m2_tab[idx], lrq = lr_tab[idx];
    const double m2v = c.quant ? m2q : 1.0;
    const double u_cmd = c.quant ? 2.0 / (1.0 + m2v) * Kx[i] : Kx[i];
    const double a = on ? u_cmd : 0.0;
    const double r = uniform(keys[i], 2 * k + 1);
    const double p_gb = p_bar[i] / ((1 - p_bar[i]) * c.burst_len);
    const bool now_bad = bad[i] != 0.0 ? r >= c.stay_bad : r < p_gb;
    eta[i] = c.ge ? 1.0 - bad[i] : (r >= p_bar[i] ? 1.0 : 0.0);
    bad[i] = c.ge ? (now_bad ? 1.0 : 0.0) : bad[i];
    const bool on_env = on & (div[i] == 0.0);
    const double uv = (on_env & (a == a)) ? a : 0.0;
    const double mag = std::fabs(uv);
    const bool fin = std::isfinite(mag) & (mag > 0);
    u[i] = uv;
    m2[i] = m2v;
    viol[i] = c.quant & violation & on & on_env;
    safe[i] = fin ? mag : 1.0;
    lrho[i] = c.quant ? lrq : 0.0;
  }
}

// exp's arguments (j log ρ at j = l − 1, l, l + 1, with l = ⌊log|u| / log ρ⌋), three rows.
void exponents(int64_t n, int64_t row, const double* __restrict__ lg, const double* __restrict__ lrho,
               double* __restrict__ arg) {
  for (int64_t i = 0; i < n; ++i) {
    const double l = std::floor(lg[i] / lrho[i]);
    arg[i] = (l - 1) * lrho[i];
    arg[row + i] = l * lrho[i];
    arg[2 * row + i] = (l + 1) * lrho[i];
  }
}

// The env (quantizer.log_quantize's choice, eq:quantizer_decomp, eq:plant, the switch, divergence)
// and the metrics' running reductions, on the recorded state x(k + 1).
void env(int64_t n, Shared c, int64_t k, double on_f, int64_t row, const double* __restrict__ u,
         const double* __restrict__ safe, const double* __restrict__ ex, const double* __restrict__ m2,
         const double* __restrict__ eta, const int64_t* __restrict__ viol, const int64_t* __restrict__ t_d,
         const double* __restrict__ A_w, const double* __restrict__ B_w, int64_t N,
         double* __restrict__ x0, double* __restrict__ x1, double* __restrict__ xp0, double* __restrict__ xp1,
         double* __restrict__ xn, double* __restrict__ qs, double* __restrict__ div, double* __restrict__ ack,
         double* __restrict__ peak, double* __restrict__ tail, int64_t* __restrict__ last_above,
         int64_t* __restrict__ first_div, double* __restrict__ iae, double* __restrict__ effort,
         int64_t* __restrict__ delivered, int64_t* __restrict__ violations, double* __restrict__ level_sum,
         double* __restrict__ peak_after) {
  const int64_t k1 = k + 1;
  const bool in_tail = k1 >= c.tail_from;
  for (int64_t i = 0; i < n; ++i) {
    const double mag = std::fabs(u[i]), s = safe[i];
    const bool fin = std::isfinite(mag) & (mag > 0);
    const double e0 = ex[i], e1 = ex[row + i], e2 = ex[2 * row + i];
    const bool down = e1 < s, up = (down ? e1 : e2) >= s;
    double qv = (down & !up) ? e0 : ((!down & up) ? e2 : e1);
    qv = fin ? qv : (std::isinf(mag) ? mag : 0.0);
    const double v = c.quant ? std::copysign(qv, u[i]) : u[i];
    qs[i] = v - 0.5 * (1.0 + m2[i]) * u[i];
    const double applied = v * eta[i];
    const bool sw = k >= t_d[i];
    const double w00 = A_w[i], w01 = A_w[N + i], w10 = A_w[2 * N + i], w11 = A_w[3 * N + i];
    const double wb0 = B_w[i], wb1 = B_w[N + i];
    const double a00 = sw ? w00 : c.A00, a01 = sw ? w01 : c.A01, a10 = sw ? w10 : c.A10, a11 = sw ? w11 : c.A11;
    const double b0 = sw ? wb0 : c.B0, b1 = sw ? wb1 : c.B1;
    const double X0 = x0[i], X1 = x1[i];
    const double n0 = (a00 * X0 + a01 * X1) + b0 * applied, n1 = (a10 * X0 + a11 * X1) + b1 * applied;
    const double norm = std::sqrt(std::fma(n1, n1, n0 * n0));
    const bool was = div[i] != 0.0, hold = was | !std::isfinite(norm);
    xp0[i] = X0;
    xp1[i] = X1;
    x0[i] = hold ? X0 : n0;
    x1[i] = hold ? X1 : n1;
    const double xnv = hold ? xn[i] : norm;
    xn[i] = xnv;
    const bool dv = was | !(norm < c.x_div);
    div[i] = dv ? 1.0 : 0.0;
    ack[i] = eta[i];
    const double cl = clean(xnv);
    peak[i] = maximum(peak[i], cl);
    tail[i] = in_tail ? maximum(tail[i], cl) : tail[i];
    last_above[i] = cl > c.tol ? k1 : last_above[i];
    first_div[i] = (dv & (first_div[i] < 0)) ? k1 : first_div[i];
    iae[i] = iae[i] + cl;
    effort[i] = effort[i] + std::fabs(v);
    delivered[i] += static_cast<int64_t>(eta[i]);
    violations[i] += viol[i];
    level_sum[i] = level_sum[i] + m2[i] * on_f;
    peak_after[i] = k1 >= t_d[i] ? maximum(peak_after[i], cl) : peak_after[i];
  }
}

}  // namespace

extern "C" void rl_vs_aqc_fused(
    int64_t N, int64_t H, int64_t block, int threads,
    // the state of fused.initial_state, updated in place; vectors component-major (2, N)
    double* x, double* xn, double* x_prev, double* K, double* q_s, uint8_t* ack, uint8_t* diverged, uint8_t* bad,
    double* peak, double* tail, int64_t* last_above, int64_t* first_div, double* iae, double* effort,
    int64_t* delivered, int64_t* violations, double* level_sum, double* peak_after,
    // per plant: A_w (2, 2, N), B_w (2, N), t_d, p_bar, keys
    const double* A_w, const double* B_w, const int64_t* t_d, const double* p_bar, const int64_t* keys,
    // shared: A, A_s, P, R_inv (2, 2) row-major, B, B_pinv, K0 (2), the level table (n_levels)
    const double* A, const double* B, const double* A_s, const double* P, const double* R_inv,
    const double* B_pinv, const double* K0, const double* m2_tab, const double* log_rho_tab,
    const double* delta_up, int64_t n_levels,
    double L, double q, double gamma, double x_div, double tol, double burst_len,
    int64_t k_on, int64_t tail_from, int64_t fixed_level, int quantized, int gilbert_elliott) {
  const Shared c{A_s[0], A_s[1], A_s[2], A_s[3], B[0], B[1], P[0], P[1], P[2], P[3], K0[0], K0[1],
                 R_inv[0], R_inv[1], R_inv[2], R_inv[3], A[0], A[1], A[2], A[3], q * B_pinv[0], q * B_pinv[1],
                 L, 1.0 - gamma, 1.0 / burst_len, burst_len, x_div, tol, n_levels, fixed_level, tail_from,
                 fixed_level >= 0, gilbert_elliott != 0, quantized != 0};
  const int64_t n_blocks = (N + block - 1) / block;
#pragma omp parallel num_threads(threads)
  {
    // a block's scratch, a row per quantity (its plants contiguous); its flags as 0.0/1.0
    std::vector<double> buf(17 * block);
    double *Kx = buf.data(), *dmax = Kx + block, *u = dmax + block, *m2 = u + block, *safe = m2 + block;
    double *lrho = safe + block, *lg = lrho + block, *eta = lg + block, *ackd = eta + block;
    double *divd = ackd + block, *badd = divd + block, *arg = badd + block, *ex = arg + 3 * block;
    std::vector<int64_t> ibuf(2 * block);
    int64_t *count = ibuf.data(), *viol = count + block;
#pragma omp for schedule(static)
    for (int64_t b = 0; b < n_blocks; ++b) {
      const int64_t p0 = b * block, nb = std::min(block, N - p0);
      for (int64_t i = 0; i < nb; ++i) {
        ackd[i] = ack[p0 + i];
        divd[i] = diverged[p0 + i];
        badd[i] = bad[p0 + i];
      }
      double *x0 = x + p0, *x1 = x + N + p0, *xp0 = x_prev + p0, *xp1 = x_prev + N + p0;
      double *K0p = K + p0, *K1p = K + N + p0;
      for (int64_t k = 0; k < H; ++k) {
        const bool on = k >= k_on, on_prev = (k >= 1) & (k - 1 >= k_on);
        if (!on_prev) {  // K(k − 1) is K0 until the controller was on
          std::fill(K0p, K0p + nb, c.K00);
          std::fill(K1p, K1p + nb, c.K01);
        }
        policy(nb, c, on_prev ? 1.0 : 0.0, ackd, x0, x1, xp0, xp1, q_s + p0, K0p, K1p, Kx, dmax);
        if (c.quant) count_levels(nb, n_levels, delta_up, dmax, count);
        else std::fill(count, count + nb, int64_t{0});
        command(nb, c, k, on, count, Kx, divd, keys + p0, p_bar + p0, m2_tab, log_rho_tab, badd, eta, u, m2, viol,
                safe, lrho);
        if (c.quant) {
          vmdLn(static_cast<int>(nb), safe, lg, VML_MODE);
          exponents(nb, block, lg, lrho, arg);
          for (int r = 0; r < 3; ++r) vmdExp(static_cast<int>(nb), arg + r * block, ex + r * block, VML_MODE);
        }
        env(nb, c, k, on ? 1.0 : 0.0, block, u, safe, ex, m2, eta, viol, t_d + p0, A_w + p0, B_w + p0, N,
            x0, x1, xp0, xp1, xn + p0, q_s + p0, divd, ackd, peak + p0, tail + p0, last_above + p0, first_div + p0,
            iae + p0, effort + p0, delivered + p0, violations + p0, level_sum + p0, peak_after + p0);
      }
      for (int64_t i = 0; i < nb; ++i) {
        ack[p0 + i] = ackd[i] != 0.0;
        diverged[p0 + i] = divd[i] != 0.0;
        bad[p0 + i] = badd[i] != 0.0;
      }
    }
  }
}
