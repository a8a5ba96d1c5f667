// One whole DDPG update in one native call (torcs_lab.agent.native loads it; the maths is the
// same as the Python fused update in torcs_lab/agent/fast_update.py and the autograd reference
// in torcs_lab/agent/ddpg.py).
//
// * Matrix products: MKL's sgemm_ as exported by libtorch_cpu (the same routine torch.mm calls
//   for float32 on CPU), found at load time with dlsym; when it is not there (another BLAS
//   build), at::mm_out / addmm_ on views of the same buffers. All outputs go to preallocated
//   buffers, row-major, written where the next step reads them (the critic's first layer
//   writes straight into the [h1, a] concatenation).
// * Everything else is plain loops: bias + ReLU, layer norm forward and backward, activation
//   backward from the activation's output, bias-gradient column sums, the tanh output head, TD
//   target and losses. tanh / elu / selu forward use ATen's vectorised in-place kernels on views
//   of the buffers (they need exp; ReLU, the paper's choice, does not).
// * Adam + the soft target update are one pass per layer, run as soon as the backward pass no
//   longer needs the layer's old weights: its gradient and weights are still in cache then.
//
// The hot loops are compiled for the baseline x86-64 and, with GCC's target_clones, also for
// x86-64-v3 (AVX2+FMA: Zen 1, Haswell) and x86-64-v4 (AVX-512); the CPU picks at load time.

#include <ATen/ATen.h>
#include <torch/csrc/utils/pybind.h>
#include <ATen/Parallel.h>

#include <dlfcn.h>
#include <sys/mman.h>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 11 && \
    !defined(TL_NO_CLONES)
#define TL_CLONES __attribute__((target_clones("default", "arch=x86-64-v3", "arch=x86-64-v4")))
#else
#define TL_CLONES
#endif
#define TL_INLINE inline __attribute__((always_inline))

namespace {

enum Act : int { RELU = 0, TANH = 1, ELU = 2, SELU = 3 };
constexpr float kSeluAlpha = 1.6732632423543772f;
constexpr float kSeluScale = 1.0507009873554805f;
constexpr int64_t kLanes = 16;  // independent partial sums in row reductions

// ------------------------------------------------------------------ matrix products

using sgemm_t = void (*)(const char*, const char*, const int*, const int*, const int*,
                         const float*, const float*, const int*, const float*, const int*,
                         const float*, float*, const int*);

sgemm_t find_sgemm() {
  const char* force = std::getenv("TORCS_LAB_NATIVE_GEMM");
  if (force != nullptr && std::string(force) == "aten") return nullptr;
  void* sym = nullptr;
  if (void* lib = dlopen("libtorch_cpu.so", RTLD_NOLOAD | RTLD_LAZY)) {
    sym = dlsym(lib, "sgemm_");
    dlclose(lib);
  }
  if (sym == nullptr) sym = dlsym(RTLD_DEFAULT, "sgemm_");
  return reinterpret_cast<sgemm_t>(sym);
}

sgemm_t g_sgemm = nullptr;
bool g_sgemm_checked = false;

sgemm_t sgemm() {
  if (!g_sgemm_checked) {
    g_sgemm = find_sgemm();
    g_sgemm_checked = true;
  }
  return g_sgemm;
}

struct Product {  // one row-major product C (MxN) = op(A) (MxK) @ op(B) (KxN)
  bool ta, tb;
  int64_t m, n, k, lda, ldb, ldc;
};

std::vector<Product>* g_log = nullptr;  // set while an Update records its products

// Seconds spent per part while profiling (set_profiling): products, Adam + target passes,
// everything else is the step's total minus those two.
struct Profile {
  bool on = false;
  double gemm = 0.0, adam = 0.0, total = 0.0;
  int64_t steps = 0;
  std::vector<double> per_product;  // seconds by position of the product in the step
  size_t index = 0;
};
Profile g_prof;

using Clock = std::chrono::steady_clock;
inline double since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

void aten_gemm(bool ta, bool tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a,
               int64_t lda, const float* b, int64_t ldb, float beta, float* c, int64_t ldc) {
  auto opt = at::TensorOptions().dtype(at::kFloat);
  at::Tensor A = ta ? at::from_blob(const_cast<float*>(a), {k, m}, {lda, 1}, opt).t()
                    : at::from_blob(const_cast<float*>(a), {m, k}, {lda, 1}, opt);
  at::Tensor B = tb ? at::from_blob(const_cast<float*>(b), {n, k}, {ldb, 1}, opt).t()
                    : at::from_blob(const_cast<float*>(b), {k, n}, {ldb, 1}, opt);
  at::Tensor C = at::from_blob(c, {m, n}, {ldc, 1}, opt);
  if (beta == 0.0f) {
    at::mm_out(C, A, B);
    if (alpha != 1.0f) C.mul_(alpha);
  } else {
    C.addmm_(A, B, beta, alpha);
  }
}

// Row-major C = alpha op(A) op(B) + beta C. A row-major matrix is its transpose in column-major
// order, so this is the column-major C^T = op(B)^T op(A)^T with the operands swapped. Called
// inside a parallel region (the weight-gradient blocks), MKL runs on that one thread.
void gemm(bool ta, bool tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a,
          int64_t lda, const float* b, int64_t ldb, float beta, float* c, int64_t ldc) {
  if (g_log != nullptr) g_log->push_back({ta, tb, m, n, k, lda, ldb, ldc});
  const bool prof = g_prof.on;
  const auto t0 = prof ? Clock::now() : Clock::time_point();
  if (sgemm_t f = sgemm()) {
    const char tA = tb ? 'T' : 'N', tB = ta ? 'T' : 'N';
    const int M = static_cast<int>(n), N = static_cast<int>(m), K = static_cast<int>(k);
    const int LDA = static_cast<int>(ldb), LDB = static_cast<int>(lda),
              LDC = static_cast<int>(ldc);
    f(&tA, &tB, &M, &N, &K, &alpha, b, &LDA, a, &LDB, &beta, c, &LDC);
  } else {
    aten_gemm(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  }
  if (prof) {
    const double dt = since(t0);
    g_prof.gemm += dt;
    if (g_prof.per_product.size() <= g_prof.index) g_prof.per_product.resize(g_prof.index + 1);
    g_prof.per_product[g_prof.index++] += dt;
  }
}

// ------------------------------------------------------------------ elementwise kernels

TL_INLINE float lane_sum(const float* acc) {
  float s = 0.0f;
  for (int64_t u = 0; u < kLanes; ++u) s += acc[u];
  return s;
}

// z[r, :n] += bias, then ReLU when relu (rows ld apart).
TL_CLONES void bias_act(float* __restrict z, int64_t ld, int64_t rows, int64_t n,
                        const float* __restrict bias, bool relu) {
  for (int64_t r = 0; r < rows; ++r) {
    float* __restrict zr = z + r * ld;
    if (relu) {
      for (int64_t j = 0; j < n; ++j) {
        const float v = zr[j] + bias[j];
        zr[j] = v > 0.0f ? v : 0.0f;
      }
    } else {
      for (int64_t j = 0; j < n; ++j) zr[j] += bias[j];
    }
  }
}

// Layer norm of each row of z (+ bias, kept in z for the backward pass) into h, then ReLU when
// relu; mean and 1/std per row are kept for the backward pass.
TL_CLONES void ln_forward(float* __restrict z, int64_t rows, int64_t n, const float* __restrict bias,
                          const float* __restrict gamma, const float* __restrict beta, float eps,
                          float* __restrict h, float* __restrict mean, float* __restrict rstd,
                          bool relu) {
  const int64_t nb = n - n % kLanes;
  for (int64_t r = 0; r < rows; ++r) {
    float* __restrict zr = z + r * n;
    float* __restrict hr = h + r * n;
    float acc[kLanes] = {0.0f};
    int64_t j = 0;
    for (; j < nb; j += kLanes)
      for (int64_t u = 0; u < kLanes; ++u) {
        const float v = zr[j + u] + bias[j + u];
        zr[j + u] = v;
        acc[u] += v;
      }
    float s = lane_sum(acc);
    for (; j < n; ++j) {
      zr[j] += bias[j];
      s += zr[j];
    }
    const float mu = s / static_cast<float>(n);
    float acc2[kLanes] = {0.0f};
    for (j = 0; j < nb; j += kLanes)
      for (int64_t u = 0; u < kLanes; ++u) {
        const float d = zr[j + u] - mu;
        acc2[u] += d * d;
      }
    float ss = lane_sum(acc2);
    for (; j < n; ++j) ss += (zr[j] - mu) * (zr[j] - mu);
    const float rs = 1.0f / std::sqrt(ss / static_cast<float>(n) + eps);
    for (j = 0; j < n; ++j) {
      const float v = (zr[j] - mu) * rs * gamma[j] + beta[j];
      hr[j] = relu ? (v > 0.0f ? v : 0.0f) : v;
    }
    mean[r] = mu;
    rstd[r] = rs;
  }
}

// g <- g * act'(x), from the activation's output h (all four are invertible in that sense).
TL_CLONES void act_backward(float* __restrict g, int64_t ldg, const float* __restrict h,
                            int64_t ldh, int64_t rows, int64_t n, int act) {
  for (int64_t r = 0; r < rows; ++r) {
    float* __restrict gr = g + r * ldg;
    const float* __restrict hr = h + r * ldh;
    switch (act) {
      case RELU:
        for (int64_t j = 0; j < n; ++j) gr[j] = hr[j] > 0.0f ? gr[j] : 0.0f;
        break;
      case TANH:
        for (int64_t j = 0; j < n; ++j) gr[j] = gr[j] * (1.0f - hr[j] * hr[j]);
        break;
      case ELU:
        for (int64_t j = 0; j < n; ++j) gr[j] = hr[j] <= 0.0f ? gr[j] * (hr[j] + 1.0f) : gr[j];
        break;
      default:  // SELU
        for (int64_t j = 0; j < n; ++j)
          gr[j] = hr[j] <= 0.0f ? gr[j] * (hr[j] + kSeluScale * kSeluAlpha) : gr[j] * kSeluScale;
    }
  }
}

// out[j] = sum over rows of g[r, j] (the bias gradient).
TL_CLONES void colsum(const float* __restrict g, int64_t ld, int64_t rows, int64_t n,
                      float* __restrict out) {
  for (int64_t j = 0; j < n; ++j) out[j] = g[j];
  for (int64_t r = 1; r < rows; ++r) {
    const float* __restrict gr = g + r * ld;
    for (int64_t j = 0; j < n; ++j) out[j] += gr[j];
  }
}

// Layer norm backward, in place: g (grad of the norm's output) becomes the grad of its input;
// dgamma / dbeta get the affine parameters' gradients.
TL_CLONES void ln_backward(float* __restrict g, const float* __restrict z,
                           const float* __restrict mean, const float* __restrict rstd,
                           const float* __restrict gamma, float* __restrict dgamma,
                           float* __restrict dbeta, int64_t rows, int64_t n) {
  const int64_t nb = n - n % kLanes;
  for (int64_t j = 0; j < n; ++j) dgamma[j] = dbeta[j] = 0.0f;
  const float inv_n = 1.0f / static_cast<float>(n);
  for (int64_t r = 0; r < rows; ++r) {
    float* __restrict gr = g + r * n;
    const float* __restrict zr = z + r * n;
    const float mu = mean[r], rs = rstd[r];
    float a1[kLanes] = {0.0f}, a2[kLanes] = {0.0f};
    int64_t j = 0;
    for (; j < nb; j += kLanes)
      for (int64_t u = 0; u < kLanes; ++u) {
        const float xh = (zr[j + u] - mu) * rs, gv = gr[j + u];
        dgamma[j + u] += gv * xh;
        dbeta[j + u] += gv;
        const float gy = gv * gamma[j + u];
        a1[u] += gy;
        a2[u] += gy * xh;
      }
    float c1 = lane_sum(a1), c2 = lane_sum(a2);
    for (; j < n; ++j) {
      const float xh = (zr[j] - mu) * rs, gv = gr[j];
      dgamma[j] += gv * xh;
      dbeta[j] += gv;
      c1 += gv * gamma[j];
      c2 += gv * gamma[j] * xh;
    }
    c1 *= inv_n;
    c2 *= inv_n;
    for (j = 0; j < n; ++j) {
      const float xh = (zr[j] - mu) * rs;
      gr[j] = rs * (gr[j] * gamma[j] - c1 - xh * c2);
    }
  }
}

struct AdamCoef {
  float step_size, inv_bc2_sqrt, eps, one_minus_b1, b2, one_minus_b2, wd, tau;
};

// Adam (L2 weight decay added to the gradient, as torch.optim.Adam) on p from g, then the soft
// target update t <- lerp(t, p, tau), in one pass:
//   g += wd p;  m += (1 - b1)(g - m);  v = b2 v + (1 - b2) g g;
//   p -= step_size m / (sqrt(v) / sqrt(1 - b2^t) + eps);  t += tau (p - t)
// A division and a square root per element made it bound by the divider (one vdivps and one
// vsqrtps per 16 floats take longer than streaming the five arrays from L3), so the x86 paths
// below multiply by 1/sqrt(1 - b2^t) and take 1/denominator as the hardware reciprocal plus
// one Newton step (relative error ~2^-23: float rounding); every element of a segment takes
// the same path (masked tails), so results do not depend on how the segment is split.
TL_CLONES void adam_target_generic(float* __restrict p, const float* __restrict g,
                                   float* __restrict m, float* __restrict v, float* __restrict t,
                                   int64_t n, AdamCoef c) {
  const bool small_tau = c.tau < 0.5f;
  const float one_minus_tau = 1.0f - c.tau;
  for (int64_t i = 0; i < n; ++i) {
    const float gi = c.wd != 0.0f ? g[i] + p[i] * c.wd : g[i];
    const float mi = m[i] + c.one_minus_b1 * (gi - m[i]);
    const float vi = v[i] * c.b2 + c.one_minus_b2 * gi * gi;
    const float denom = std::sqrt(vi) * c.inv_bc2_sqrt + c.eps;
    const float pi = p[i] - c.step_size * mi / denom;
    m[i] = mi;
    v[i] = vi;
    p[i] = pi;
    t[i] = small_tau ? t[i] + c.tau * (pi - t[i]) : pi - (pi - t[i]) * one_minus_tau;
  }
}

#if defined(__x86_64__) && defined(__GNUC__) && !defined(TL_NO_CLONES)
#define TL_X86_KERNELS 1
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC 12's own _mm512_undefined_ps

__attribute__((target("avx512f"))) void adam_target_avx512(float* p, const float* g, float* m,
                                                           float* v, float* t, int64_t n,
                                                           AdamCoef c) {
  const __m512 b1c = _mm512_set1_ps(c.one_minus_b1), b2 = _mm512_set1_ps(c.b2),
               b2c = _mm512_set1_ps(c.one_minus_b2), ib = _mm512_set1_ps(c.inv_bc2_sqrt),
               eps = _mm512_set1_ps(c.eps), ss = _mm512_set1_ps(c.step_size),
               wd = _mm512_set1_ps(c.wd), tau = _mm512_set1_ps(c.tau),
               omt = _mm512_set1_ps(1.0f - c.tau), two = _mm512_set1_ps(2.0f);
  const bool decay = c.wd != 0.0f, small_tau = c.tau < 0.5f;
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 k = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1u);
    __m512 gi = _mm512_maskz_loadu_ps(k, g + i);
    __m512 pi = _mm512_maskz_loadu_ps(k, p + i);
    if (decay) gi = _mm512_fmadd_ps(pi, wd, gi);
    __m512 mi = _mm512_maskz_loadu_ps(k, m + i);
    mi = _mm512_fmadd_ps(b1c, _mm512_sub_ps(gi, mi), mi);
    __m512 vi = _mm512_maskz_loadu_ps(k, v + i);
    vi = _mm512_fmadd_ps(_mm512_mul_ps(b2c, gi), gi, _mm512_mul_ps(vi, b2));
    const __m512 d = _mm512_fmadd_ps(_mm512_sqrt_ps(vi), ib, eps);
    __m512 r = _mm512_rcp14_ps(d);
    r = _mm512_mul_ps(r, _mm512_fnmadd_ps(d, r, two));
    pi = _mm512_fnmadd_ps(_mm512_mul_ps(ss, mi), r, pi);
    __m512 ti = _mm512_maskz_loadu_ps(k, t + i);
    ti = small_tau ? _mm512_fmadd_ps(tau, _mm512_sub_ps(pi, ti), ti)
                   : _mm512_fnmadd_ps(_mm512_sub_ps(pi, ti), omt, pi);
    _mm512_mask_storeu_ps(m + i, k, mi);
    _mm512_mask_storeu_ps(v + i, k, vi);
    _mm512_mask_storeu_ps(p + i, k, pi);
    _mm512_mask_storeu_ps(t + i, k, ti);
  }
}

__attribute__((target("avx2,fma"))) void adam_target_avx2(float* p, const float* g, float* m,
                                                          float* v, float* t, int64_t n,
                                                          AdamCoef c) {
  const __m256 b1c = _mm256_set1_ps(c.one_minus_b1), b2 = _mm256_set1_ps(c.b2),
               b2c = _mm256_set1_ps(c.one_minus_b2), ib = _mm256_set1_ps(c.inv_bc2_sqrt),
               eps = _mm256_set1_ps(c.eps), ss = _mm256_set1_ps(c.step_size),
               wd = _mm256_set1_ps(c.wd), tau = _mm256_set1_ps(c.tau),
               omt = _mm256_set1_ps(1.0f - c.tau), two = _mm256_set1_ps(2.0f);
  const bool decay = c.wd != 0.0f, small_tau = c.tau < 0.5f;
  const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  for (int64_t i = 0; i < n; i += 8) {
    const int left = n - i >= 8 ? 8 : static_cast<int>(n - i);
    const __m256i k = _mm256_cmpgt_epi32(_mm256_set1_epi32(left), lane);
    __m256 gi = _mm256_maskload_ps(g + i, k);
    __m256 pi = _mm256_maskload_ps(p + i, k);
    if (decay) gi = _mm256_fmadd_ps(pi, wd, gi);
    __m256 mi = _mm256_maskload_ps(m + i, k);
    mi = _mm256_fmadd_ps(b1c, _mm256_sub_ps(gi, mi), mi);
    __m256 vi = _mm256_maskload_ps(v + i, k);
    vi = _mm256_fmadd_ps(_mm256_mul_ps(b2c, gi), gi, _mm256_mul_ps(vi, b2));
    const __m256 d = _mm256_fmadd_ps(_mm256_sqrt_ps(vi), ib, eps);
    __m256 r = _mm256_rcp_ps(d);
    r = _mm256_mul_ps(r, _mm256_fnmadd_ps(d, r, two));
    pi = _mm256_fnmadd_ps(_mm256_mul_ps(ss, mi), r, pi);
    __m256 ti = _mm256_maskload_ps(t + i, k);
    ti = small_tau ? _mm256_fmadd_ps(tau, _mm256_sub_ps(pi, ti), ti)
                   : _mm256_fnmadd_ps(_mm256_sub_ps(pi, ti), omt, pi);
    _mm256_maskstore_ps(m + i, k, mi);
    _mm256_maskstore_ps(v + i, k, vi);
    _mm256_maskstore_ps(p + i, k, pi);
    _mm256_maskstore_ps(t + i, k, ti);
  }
}
#pragma GCC diagnostic pop
#endif

using adam_fn = void (*)(float*, const float*, float*, float*, float*, int64_t, AdamCoef);

adam_fn pick_adam() {
#ifdef TL_X86_KERNELS
  const char* force = std::getenv("TORCS_LAB_NATIVE_ADAM");  // generic | avx2 | avx512
  const std::string want = force != nullptr ? force : "";
  __builtin_cpu_init();
  if (want != "generic" && want != "avx2" && __builtin_cpu_supports("avx512f"))
    return adam_target_avx512;
  if (want != "generic" && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
    return adam_target_avx2;
#endif
  return [](float* p, const float* g, float* m, float* v, float* t, int64_t n, AdamCoef c) {
    adam_target_generic(p, g, m, v, t, n, c);
  };
}

const adam_fn adam_target = pick_adam();

std::string adam_kernel() {
#ifdef TL_X86_KERNELS
  if (adam_target == adam_target_avx512) return "avx512";
  if (adam_target == adam_target_avx2) return "avx2";
#endif
  return "generic";
}

// Row (or column) blocks of an elementwise pass on the intra-op threads when there is enough
// work to pay for it (each row's arithmetic is the same whatever the split, so results do
// not depend on the thread count).
constexpr int64_t kMinElemsPerTask = 1 << 16;  // batch 32: serial (a region costs more)
constexpr int64_t kAdamGrain = 8192;  // floats per Adam task with several threads
constexpr int64_t kBlockFloats = 16384;  // weight-gradient block (64 KiB: stays in L2)

template <typename F>
void par_blocks(int64_t count, int64_t width, const F& f) {
  const int64_t grain = std::max<int64_t>(1, kMinElemsPerTask / std::max<int64_t>(width, 1));
  if (count <= grain || at::get_num_threads() == 1) {
    f(0, count);
    return;
  }
  at::parallel_for(0, count, grain, f);
}

void bias_act_par(float* z, int64_t ld, int64_t rows, int64_t n, const float* bias, bool relu) {
  par_blocks(rows, n, [&](int64_t r0, int64_t r1) {
    bias_act(z + r0 * ld, ld, r1 - r0, n, bias, relu);
  });
}

void act_backward_par(float* g, int64_t ldg, const float* h, int64_t ldh, int64_t rows,
                      int64_t n, int act) {
  par_blocks(rows, n, [&](int64_t r0, int64_t r1) {
    act_backward(g + r0 * ldg, ldg, h + r0 * ldh, ldh, r1 - r0, n, act);
  });
}

void colsum_par(const float* g, int64_t ld, int64_t rows, int64_t n, float* out) {
  par_blocks(n, rows, [&](int64_t j0, int64_t j1) { colsum(g + j0, ld, rows, j1 - j0, out + j0); });
}

void ln_forward_par(float* z, int64_t rows, int64_t n, const float* bias, const float* gamma,
                    const float* beta, float eps, float* h, float* mean, float* rstd,
                    bool relu) {
  par_blocks(rows, n, [&](int64_t r0, int64_t r1) {
    ln_forward(z + r0 * n, r1 - r0, n, bias, gamma, beta, eps, h + r0 * n, mean + r0,
               rstd + r0, relu);
  });
}

// ------------------------------------------------------------------ the update

struct Lin {  // offsets (in floats) of one layer's parameters in its network's flat tensor
  int64_t in = 0, out = 0, w = 0, b = 0, gamma = -1, beta = -1, end = 0;
};

struct Net {  // flat parameters, gradient, Adam moments and target copy of one network
  at::Tensor p, g, m, v, t;
  float *P = nullptr, *G = nullptr, *M = nullptr, *V = nullptr, *T = nullptr;
  float lr = 0.0f, wd = 0.0f;
  void bind() {
    P = p.data_ptr<float>();
    G = g.data_ptr<float>();
    M = m.data_ptr<float>();
    V = v.data_ptr<float>();
    T = t.data_ptr<float>();
  }
};

struct ActorBufs {
  std::vector<float*> z, h, mean, rstd;
  std::vector<at::Tensor> h_view;  // for the ATen activations
  float *o = nullptr, *tanh = nullptr, *a = nullptr;
};

struct CriticBufs {
  float* c = nullptr;  // [h1, a], B x (h1 + A)
  std::vector<float*> h;  // h[k] for k >= 1
  std::vector<at::Tensor> h_view;  // [0]: the h1 columns of c
  float* q = nullptr;
};

class Update {
 public:
  Update(int64_t obs_dim, int64_t action_dim, std::vector<int64_t> actor_hidden,
         std::vector<int64_t> critic_hidden, int64_t activation, bool layer_norm, double ln_eps,
         std::vector<at::Tensor> actor, std::vector<at::Tensor> critic, at::Tensor out_k,
         at::Tensor out_scale, at::Tensor out_offset, double gamma, double tau, double actor_lr,
         double critic_lr, double weight_decay, double beta1, double beta2, double eps)
      : obs_(obs_dim), adim_(action_dim), ah_(std::move(actor_hidden)),
        ch_(std::move(critic_hidden)), act_(static_cast<int>(activation)), ln_(layer_norm),
        ln_eps_(static_cast<float>(ln_eps)), gamma_(static_cast<float>(gamma)),
        tau_(static_cast<float>(tau)), beta1_(beta1), beta2_(beta2),
        eps_(static_cast<float>(eps)) {
    TORCH_CHECK(act_ >= RELU && act_ <= SELU, "activation code ", activation);
    TORCH_CHECK(!ah_.empty() && ch_.size() >= 2, "actor needs >= 1, critic >= 2 hidden layers");
    TORCH_CHECK(actor.size() == 5 && critic.size() == 5, "want (param, grad, m, v, target)");
    net_init(an_, actor, actor_lr, 0.0);
    net_init(cn_, critic, critic_lr, weight_decay);
    int64_t off = 0, d = obs_;
    for (int64_t hsz : ah_) {
      Lin l;
      l.in = d;
      l.out = hsz;
      l.w = off;
      l.b = l.w + hsz * d;
      off = l.b + hsz;
      if (ln_) {
        l.gamma = off;
        l.beta = off + hsz;
        off += 2 * hsz;
      }
      l.end = off;
      al_.push_back(l);
      d = hsz;
    }
    aout_ = linear(off, d, adim_);
    off = aout_.end;
    TORCH_CHECK(off == an_.p.numel(), "actor: ", off, " parameters by layout, flat has ",
                an_.p.numel());
    off = 0;
    for (size_t k = 0; k < ch_.size(); ++k) {
      const int64_t in = k == 0 ? obs_ : (k == 1 ? ch_[0] + adim_ : ch_[k - 1]);
      cl_.push_back(linear(off, in, ch_[k]));
      off = cl_.back().end;
    }
    cout_ = linear(off, ch_.back(), 1);
    off = cout_.end;
    TORCH_CHECK(off == cn_.p.numel(), "critic: ", off, " parameters by layout, flat has ",
                cn_.p.numel());
    k_ = out_k.contiguous();
    scale_ = out_scale.contiguous();
    offset_ = out_offset.contiguous();
    TORCH_CHECK(k_.numel() == adim_ && scale_.numel() == adim_ && offset_.numel() == adim_);
    gain_.resize(adim_);
    for (int64_t i = 0; i < adim_; ++i)
      gain_[i] = scale_.data_ptr<float>()[i] * k_.data_ptr<float>()[i];
    losses_ = at::zeros({3}, at::TensorOptions().dtype(at::kFloat));
  }

  // One update on the batch; returns tensor([critic_loss, actor_loss, q_mean]). actor_step /
  // critic_step are the Adam step counts to use (already incremented by the caller).
  at::Tensor step(const at::Tensor& obs, const at::Tensor& action, const at::Tensor& reward,
                  const at::Tensor& next_obs, const at::Tensor& terminated, int64_t actor_step,
                  int64_t critic_step) {
    settle();
    return run_step(obs, action, reward, next_obs, terminated, actor_step, critic_step);
  }

  at::Tensor run_step(const at::Tensor& obs, const at::Tensor& action, const at::Tensor& reward,
                      const at::Tensor& next_obs, const at::Tensor& terminated,
                      int64_t actor_step, int64_t critic_step) {
    if (!g_prof.on) return step_impl(obs, action, reward, next_obs, terminated, actor_step,
                                     critic_step);
    const auto t0 = Clock::now();
    g_prof.index = 0;
    at::Tensor out = step_impl(obs, action, reward, next_obs, terminated, actor_step,
                               critic_step);
    g_prof.total += since(t0);
    g_prof.steps += 1;
    return out;
  }

  at::Tensor step_impl(const at::Tensor& obs, const at::Tensor& action,
                       const at::Tensor& reward, const at::Tensor& next_obs,
                       const at::Tensor& terminated, int64_t actor_step, int64_t critic_step) {
    const int64_t B = obs.size(0);
    check_input(obs, B, obs_, "obs");
    check_input(action, B, adim_, "action");
    check_input(reward, B, 1, "reward");
    check_input(next_obs, B, obs_, "next_obs");
    check_input(terminated, B, 1, "terminated");
    if (B != batch_ || at::get_num_threads() > scratch_threads_) allocate(B);
    const float* s = obs.data_ptr<float>();
    const float* a = action.data_ptr<float>();
    const float* r = reward.data_ptr<float>();
    const float* s2 = next_obs.data_ptr<float>();
    const float* done = terminated.data_ptr<float>();
    const AdamCoef ca = coef(an_, actor_step), cc = coef(cn_, critic_step);

    // Two independent chains of forward passes: the TD target from the target networks, and
    // mu(s) (for the actor step: the actor does not change before its own step; done now so
    // that the updated critic's forward pass follows its Adam step while it is in cache) with
    // Q(s, a). With several threads each chain runs on its own thread (its products on that
    // one thread) instead of every product split over the threads.
    auto target_chain = [&] {
      actor_forward(an_.T, s2, ta_);
      critic_forward(cn_.T, s2, ta_.a, tc_);
      for (int64_t b = 0; b < B; ++b) y_[b] = r[b] + gamma_ * ((1.0f - done[b]) * tc_.q[b]);
    };
    auto online_chain = [&] {
      actor_forward(an_.P, s, oa_);
      critic_forward(cn_.P, s, a, oc_);
    };
    if (at::get_num_threads() > 1 && g_log == nullptr && !g_prof.on) {
      at::parallel_for(0, 2, 1, [&](int64_t b0, int64_t b1) {
        for (int64_t i = b0; i < b1; ++i) {
          if (i == 0) {
            target_chain();
          } else {
            online_chain();
          }
        }
      });
    } else {  // one thread (and while recording or profiling: in the listed order)
      target_chain();
      online_chain();
    }

    // critic: L = mean((q - y)^2); Adam + target per layer inside the backward pass
    double l_q = 0.0, q_sum = 0.0;
    const float two_over_b = 2.0f / static_cast<float>(B);
    for (int64_t b = 0; b < B; ++b) {
      const float diff = oc_.q[b] - y_[b];
      gq_[b] = diff * two_over_b;
      l_q += static_cast<double>(diff) * diff;
      q_sum += oc_.q[b];
    }
    critic_backward(s, true, cc);

    // actor: L = -mean(Q(s, mu(s))) through the updated critic; only dQ/da is needed
    critic_forward(cn_.P, s, oa_.a, oc_);
    double qmu_sum = 0.0;
    const float g = -1.0f / static_cast<float>(B);
    for (int64_t b = 0; b < B; ++b) {
      qmu_sum += oc_.q[b];
      gq_[b] = g;
    }
    critic_backward(s, false, cc);
    const double pen_sum = actor_backward(s, ca);

    float* out = losses_.data_ptr<float>();
    out[0] = static_cast<float>(l_q / B);
    out[1] = static_cast<float>(-qmu_sum / B + pen_ * pen_sum / B);
    out[2] = static_cast<float>(q_sum / B);
    return losses_;
  }

  // The same update with the batch gathered here: rows `idx` of the replay storage (what
  // ReplayBuffer.sample would copy out), saving six index_select calls.
  at::Tensor step_indices(const at::Tensor& idx, const at::Tensor& obs, const at::Tensor& action,
                          const at::Tensor& reward, const at::Tensor& next_obs,
                          const at::Tensor& terminated, int64_t actor_step,
                          int64_t critic_step) {
    settle();
    gather(idx, obs, action, reward, next_obs, terminated);
    return run_step(batch_in_[0], batch_in_[1], batch_in_[2], batch_in_[3], batch_in_[4],
                    actor_step, critic_step);
  }

  // step_indices on this object's own thread: the batch is gathered now (so the caller may
  // write the replay storage as soon as this returns), the update runs meanwhile, and
  // step_wait() returns its losses. Anything else that touches the networks (actor(), step(),
  // a second begin) first waits for it; the Python agent waits before reading the parameters.
  void step_indices_begin(const at::Tensor& idx, const at::Tensor& obs,
                          const at::Tensor& action, const at::Tensor& reward,
                          const at::Tensor& next_obs, const at::Tensor& terminated,
                          int64_t actor_step, int64_t critic_step) {
    settle();
    gather(idx, obs, action, reward, next_obs, terminated);
    if (!worker_.joinable()) worker_ = std::thread([this] { work(); });
    job_actor_step_ = actor_step;
    job_critic_step_ = critic_step;
    job_threads_ = at::get_num_threads();
    error_.clear();
    signal(state_, kRunning);
  }

  // The losses of the update step_indices_begin started (waiting for it if it still runs);
  // rethrows its error. Without one in flight: the last update's losses.
  at::Tensor step_wait() {
    settle();
    if (!error_.empty()) {
      std::string e;
      e.swap(error_);
      throw std::runtime_error("background update failed: " + e);
    }
    return losses_;
  }

  ~Update() {
    if (worker_.joinable()) {
      settle();
      signal(state_, kStop);
      worker_.join();
    }
  }

 private:
  static constexpr int kIdle = 0, kRunning = 1, kStop = 2, kActor = 3;

  void gather(const at::Tensor& idx, const at::Tensor& obs, const at::Tensor& action,
              const at::Tensor& reward, const at::Tensor& next_obs,
              const at::Tensor& terminated) {
    TORCH_CHECK(idx.scalar_type() == at::kLong && idx.dim() == 1 && idx.is_contiguous(),
                "idx: want a 1-d int64 tensor");
    const int64_t B = idx.size(0), cap = obs.size(0);
    if (batch_in_.size() != 5 || batch_in_[0].size(0) != B) {
      auto opt = at::TensorOptions().dtype(at::kFloat);
      batch_in_ = {at::empty({B, obs_}, opt), at::empty({B, adim_}, opt), at::empty({B, 1}, opt),
                   at::empty({B, obs_}, opt), at::empty({B, 1}, opt)};
    }
    const at::Tensor* src[5] = {&obs, &action, &reward, &next_obs, &terminated};
    const int64_t width[5] = {obs_, adim_, 1, obs_, 1};
    const int64_t* ix = idx.data_ptr<int64_t>();
    for (int f = 0; f < 5; ++f) {
      const at::Tensor& t = *src[f];
      TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kFloat && t.is_contiguous() &&
                      t.dim() == 2 && t.size(0) == cap && t.size(1) == width[f],
                  "replay storage: want contiguous float32 (capacity, width) tensors");
      const float* from = t.data_ptr<float>();
      float* to = batch_in_[f].data_ptr<float>();
      const int64_t w = width[f];
      for (int64_t b = 0; b < B; ++b) {
        const int64_t i = ix[b];
        TORCH_CHECK(i >= 0 && i < cap, "replay index ", i, " out of range");
        std::memcpy(to + b * w, from + i * w, sizeof(float) * w);
      }
    }
  }

  void signal(std::atomic<int>& flag, int value) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      flag.store(value, std::memory_order_release);
    }
    cv_.notify_all();
  }

  // Wait until pred(): spin for spin_, then sleep on the condition variable.
  template <class Pred>
  void await(Pred pred) {
    if (pred()) return;
    const auto until = std::chrono::steady_clock::now() + spin_;
    while (std::chrono::steady_clock::now() < until) {
      for (int i = 0; i < 64; ++i) {
        if (pred()) return;
#if defined(__x86_64__)
        _mm_pause();
#endif
      }
    }
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, pred);
  }

  // The caller's side: wait until no background update is running.
  void settle() {
    await([this] {
      const int s = state_.load(std::memory_order_acquire);
      return s != kRunning && s != kActor;
    });
  }

  void work() {
    int threads = -1;
    for (;;) {
      await([this] { return state_.load(std::memory_order_acquire) != kIdle; });
      const int job = state_.load(std::memory_order_acquire);
      if (job == kStop) return;
      if (job == kActor) {
        actor_forward_rows(job_params_, job_x_, fa_, job_rows_);
        signal(state_, kIdle);
        continue;
      }
      if (job_threads_ != threads) {  // the caller's thread count (OpenMP's is per thread)
        threads = job_threads_;
        at::set_num_threads(threads);
      }
      try {
        run_step(batch_in_[0], batch_in_[1], batch_in_[2], batch_in_[3], batch_in_[4],
                 job_actor_step_, job_critic_step_);
      } catch (const std::exception& e) {
        error_ = e.what();
      }
      signal(state_, kIdle);
    }
  }

  std::thread worker_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::atomic<int> state_{kIdle};
  // How long a wait spins before it sleeps: longer than an update, because a sleeping thread
  // is woken by the kernel 0.2-0.4 ms later on a VM (measured), a spinning one at once. It
  // holds a core meanwhile, which is why the trainer uses this thread only when asked to
  // (torcs_lab.training.cores).
  std::chrono::nanoseconds spin_{std::chrono::milliseconds(20)};
  int64_t job_actor_step_ = 0, job_critic_step_ = 0, job_rows_ = 0;
  const float* job_params_ = nullptr;
  const float* job_x_ = nullptr;
  int job_threads_ = 1;
  std::string error_;

 public:
  // mu(x) of the actor whose flat parameters are `params` (the online actor or a copy with the
  // same layout, e.g. the parameter-noise actor): (n, obs) -> (n, A).
  at::Tensor actor(const at::Tensor& params, const at::Tensor& x) {
    settle();
    TORCH_CHECK(params.device().is_cpu() && params.scalar_type() == at::kFloat &&
                    params.is_contiguous() && params.numel() == an_.p.numel(),
                "params: want the actor's flat float32 parameters");
    TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.is_contiguous() &&
                    x.dim() == 2 && x.size(1) == obs_,
                "x: want a contiguous float32 (n, ", obs_, ") tensor");
    const int64_t n = x.size(0);
    if (n != fwd_rows_) {
      fwd_work_ = at::empty({actor_floats(n) + 16}, at::TensorOptions().dtype(at::kFloat));
      float* saved = cursor_;
      cursor_ = align(fwd_work_.data_ptr<float>());
      bind_actor(fa_, n);
      cursor_ = saved;
      fwd_rows_ = n;
    }
    if (worker_.joinable()) {  // on the thread whose cache holds the weights
      job_params_ = params.data_ptr<float>();
      job_x_ = x.data_ptr<float>();
      job_rows_ = n;
      signal(state_, kActor);
      settle();
    } else {
      actor_forward_rows(params.data_ptr<float>(), x.data_ptr<float>(), fa_, n);
    }
    return at::from_blob(fa_.a, {n, adim_}, at::TensorOptions().dtype(at::kFloat)).clone();
  }

  // Also write the weight gradients into the flat gradient buffers (tests compare them; the
  // update itself keeps them in a cache-sized block).
  void set_keep_grads(bool on) {
    settle();
    keep_grads_ = on;
  }

  // AgentConfig.preact_penalty (0: the paper's actor loss)
  void set_preact_penalty(double p) {
    settle();
    TORCH_CHECK(p >= 0.0, "preact_penalty ", p, " must be >= 0");
    pen_ = static_cast<float>(p);
  }

  // The learning rates of the following steps (AgentConfig.lr_decay_to: the trainer lowers
  // them as the run goes on).
  void set_learning_rates(double actor_lr, double critic_lr) {
    settle();
    TORCH_CHECK(actor_lr > 0.0 && critic_lr > 0.0, "learning rates must be > 0");
    an_.lr = static_cast<float>(actor_lr);
    cn_.lr = static_cast<float>(critic_lr);
  }

  // AgentConfig.inverting_gradients: outputs clamp(u, -1, 1) instead of tanh(u), and the
  // actor's gradient through them inverted at the bounds (Hausknecht & Stone 2016)
  void set_output_clip(bool on) {
    settle();
    clip_ = on;
  }

  // Record the products of the following steps (for the floor and its test).
  void set_recording(bool on) {
    settle();
    log_.clear();
    recording_ = on;
  }

  std::vector<std::tuple<bool, bool, int64_t, int64_t, int64_t, int64_t, int64_t, int64_t>>
  products() const {
    std::vector<std::tuple<bool, bool, int64_t, int64_t, int64_t, int64_t, int64_t, int64_t>> out;
    for (const auto& p : log_) out.emplace_back(p.ta, p.tb, p.m, p.n, p.k, p.lda, p.ldb, p.ldc);
    return out;
  }

 private:
  static Lin linear(int64_t off, int64_t in, int64_t out) {
    Lin l;
    l.in = in;
    l.out = out;
    l.w = off;
    l.b = off + in * out;
    l.end = l.b + out;
    return l;
  }

  static void net_init(Net& n, const std::vector<at::Tensor>& t, double lr, double wd) {
    for (const auto& x : t) {
      TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.is_contiguous() &&
                      x.dim() == 1,
                  "flat buffers must be contiguous 1-d float32 CPU tensors");
      TORCH_CHECK(x.numel() == t[0].numel(), "flat buffers differ in size");
    }
    n.p = t[0];
    n.g = t[1];
    n.m = t[2];
    n.v = t[3];
    n.t = t[4];
    n.lr = static_cast<float>(lr);
    n.wd = static_cast<float>(wd);
    n.bind();
  }

  static void check_input(const at::Tensor& x, int64_t B, int64_t w, const char* name) {
    TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.is_contiguous() &&
                    x.dim() == 2 && x.size(0) == B && x.size(1) == w,
                name, ": want a contiguous float32 CPU tensor of shape (", B, ", ", w, ")");
  }

  AdamCoef coef(const Net& n, int64_t step) const {
    const double s = static_cast<double>(step);
    const double bc1 = 1.0 - std::pow(beta1_, s), bc2 = 1.0 - std::pow(beta2_, s);
    AdamCoef c;
    c.step_size = static_cast<float>(n.lr / bc1);
    c.inv_bc2_sqrt = static_cast<float>(1.0 / std::sqrt(bc2));
    c.eps = eps_;
    c.one_minus_b1 = static_cast<float>(1.0 - beta1_);
    c.b2 = static_cast<float>(beta2_);
    c.one_minus_b2 = static_cast<float>(1.0 - beta2_);
    c.wd = n.wd;
    c.tau = tau_;
    return c;
  }

  // Adam + target on [begin, begin + len) of network n, gradient from g.
  void adam_range(Net& n, int64_t begin, int64_t len, const float* g, const AdamCoef& c) {
    const bool prof = g_prof.on;
    const auto t0 = prof ? Clock::now() : Clock::time_point();
    at::parallel_for(0, len, kAdamGrain, [&](int64_t b, int64_t e) {
      adam_target(n.P + begin + b, g + b, n.M + begin + b, n.V + begin + b, n.T + begin + b,
                  e - b, c);
    });
    if (prof) g_prof.adam += since(t0);
  }

  // The weight gradient gZ^T X of layer l and its Adam + target step, in blocks of rows of W
  // small enough to stay in cache between the product that makes them and the Adam pass that
  // uses them: the weight gradient never goes to memory (unless keep_grads, for tests).
  // Then the bias (and layer norm) part of the layer's segment, whose gradients are in G.
  void wgrad_adam(Net& n, const Lin& l, const float* gz, const float* x, int64_t ldx,
                  const AdamCoef& c) {
    const int64_t rows = std::max<int64_t>(1, kBlockFloats / l.in);
    const int64_t blocks = (l.out + rows - 1) / rows;
    auto block = [&](int64_t i, float* scratch) {
      const int64_t r0 = i * rows, rb = std::min(rows, l.out - r0), off = l.w + r0 * l.in;
      float* dst = keep_grads_ ? n.G + off : scratch;
      gemm(true, false, rb, l.in, batch_, 1.0f, gz + r0, l.out, x, ldx, 0.0f, dst, l.in);
      if (g_prof.on) {
        const auto t0 = Clock::now();
        adam_target(n.P + off, dst, n.M + off, n.V + off, n.T + off, rb * l.in, c);
        g_prof.adam += since(t0);
      } else {
        adam_target(n.P + off, dst, n.M + off, n.V + off, n.T + off, rb * l.in, c);
      }
    };
    if (blocks > 1 && at::get_num_threads() > 1 && !g_prof.on) {
      // several threads: whole blocks per thread (one region for the layer, each product on
      // one thread inside it) rather than every product and every Adam pass split in two
      at::parallel_for(0, blocks, 1, [&](int64_t b0, int64_t b1) {
        float* scratch = scratch_ + at::get_thread_num() * (kBlockFloats + 1024);
        for (int64_t i = b0; i < b1; ++i) block(i, scratch);
      });
    } else {
      for (int64_t i = 0; i < blocks; ++i) block(i, scratch_);
    }
    adam_range(n, l.b, l.end - l.b, n.G + l.b, c);
  }

  float* take(int64_t n) {  // carve a 64-byte aligned block out of the workspace
    float* p = cursor_;
    cursor_ += rounded(n);
    return p;
  }

  static float* align(float* p) {
    return reinterpret_cast<float*>((reinterpret_cast<uintptr_t>(p) + 63) & ~uintptr_t(63));
  }

  static int64_t rounded(int64_t n) { return (n + 15) / 16 * 16; }

  int64_t actor_floats(int64_t B) const {  // what bind_actor takes
    int64_t n = 3 * rounded(B * adim_);
    for (int64_t h : ah_) n += rounded(B * h) + (ln_ ? rounded(B * h) + 2 * rounded(B) : 0);
    return n;
  }

  void bind_actor(ActorBufs& ab, int64_t B) {
    ab.z.assign(ah_.size(), nullptr);
    ab.h.assign(ah_.size(), nullptr);
    ab.mean.assign(ah_.size(), nullptr);
    ab.rstd.assign(ah_.size(), nullptr);
    ab.h_view.clear();
    for (size_t i = 0; i < ah_.size(); ++i) {
      ab.h[i] = take(B * ah_[i]);
      ab.h_view.push_back(view(ab.h[i], B, ah_[i], ah_[i]));
      if (ln_) {
        ab.z[i] = take(B * ah_[i]);
        ab.mean[i] = take(B);
        ab.rstd[i] = take(B);
      }
    }
    ab.o = take(B * adim_);
    ab.tanh = take(B * adim_);
    ab.a = take(B * adim_);
  }

  at::Tensor view(float* p, int64_t rows, int64_t cols, int64_t ld) {
    return at::from_blob(p, {rows, cols}, {ld, 1}, at::TensorOptions().dtype(at::kFloat));
  }

  void allocate(int64_t B) {
    const int64_t wc = ch_[0] + adim_;
    int64_t maxw = std::max(obs_, wc);
    for (int64_t h : ah_) maxw = std::max(maxw, h);
    for (int64_t h : ch_) maxw = std::max(maxw, h);
    int64_t need = 2 * actor_floats(B);
    auto add = [&](int64_t n) { need += rounded(n); };
    for (int copy = 0; copy < 2; ++copy) {
      add(B * wc);
      for (size_t k = 1; k < ch_.size(); ++k) add(B * ch_[k]);
      add(B);
    }
    add(B);  // y
    add(B);  // gq
    add(B * maxw);
    add(B * maxw);
    add(B * adim_);  // ga
    add(B * adim_);  // go
    const int64_t threads = std::max<int64_t>(1, at::get_num_threads());
    add(threads * (kBlockFloats + 1024));  // a weight-gradient block per thread
    work_ = at::empty({need + 16}, at::TensorOptions().dtype(at::kFloat));
    cursor_ = align(work_.data_ptr<float>());
    bind_actor(ta_, B);
    bind_actor(oa_, B);
    for (CriticBufs* cb : {&tc_, &oc_}) {
      cb->c = take(B * wc);
      cb->h.assign(ch_.size(), nullptr);
      cb->h_view.clear();
      cb->h_view.push_back(view(cb->c, B, ch_[0], wc));
      for (size_t k = 1; k < ch_.size(); ++k) {
        cb->h[k] = take(B * ch_[k]);
        cb->h_view.push_back(view(cb->h[k], B, ch_[k], ch_[k]));
      }
      cb->q = take(B);
    }
    y_ = take(B);
    gq_ = take(B);
    g1_ = take(B * maxw);
    g2_ = take(B * maxw);
    ga_ = take(B * adim_);
    go_ = take(B * adim_);
    scratch_ = take(threads * (kBlockFloats + 1024));
    scratch_threads_ = threads;
    batch_ = B;
  }

  void aten_act(at::Tensor& v) {
    switch (act_) {
      case TANH:
        v.tanh_();
        break;
      case ELU:
        at::elu_(v, 1.0, 1.0, 1.0);
        break;
      case SELU:
        at::selu_(v);
        break;
      default:
        break;
    }
  }

  void actor_forward(const float* P, const float* x, ActorBufs& ab) {
    actor_forward_rows(P, x, ab, batch_);
  }

  void actor_forward_rows(const float* P, const float* x, ActorBufs& ab, int64_t B) {
    const float* in = x;
    for (size_t i = 0; i < al_.size(); ++i) {
      const Lin& l = al_[i];
      if (ln_) {
        gemm(false, true, B, l.out, l.in, 1.0f, in, l.in, P + l.w, l.in, 0.0f, ab.z[i], l.out);
        ln_forward_par(ab.z[i], B, l.out, P + l.b, P + l.gamma, P + l.beta, ln_eps_, ab.h[i],
                   ab.mean[i], ab.rstd[i], act_ == RELU);
      } else {
        gemm(false, true, B, l.out, l.in, 1.0f, in, l.in, P + l.w, l.in, 0.0f, ab.h[i], l.out);
        bias_act_par(ab.h[i], l.out, B, l.out, P + l.b, act_ == RELU);
      }
      if (act_ != RELU) aten_act(ab.h_view[i]);
      in = ab.h[i];
    }
    const Lin& o = aout_;
    gemm(false, true, B, adim_, o.in, 1.0f, in, o.in, P + o.w, o.in, 0.0f, ab.o, adim_);
    const float* k = k_.data_ptr<float>();
    const float* sc = scale_.data_ptr<float>();
    const float* of = offset_.data_ptr<float>();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t j = 0; j < adim_; ++j) {
        const int64_t i = b * adim_ + j;
        const float u = (ab.o[i] + P[o.b + j]) * k[j];
        const float t = clip_ ? std::min(1.0f, std::max(-1.0f, u)) : std::tanh(u);
        ab.tanh[i] = t;
        ab.a[i] = of[j] + t * sc[j];
      }
  }

  void critic_forward(const float* P, const float* s, const float* a, CriticBufs& cb) {
    const int64_t B = batch_, h1 = ch_[0], wc = h1 + adim_;
    const Lin& l1 = cl_[0];
    gemm(false, true, B, h1, obs_, 1.0f, s, obs_, P + l1.w, obs_, 0.0f, cb.c, wc);
    bias_act_par(cb.c, wc, B, h1, P + l1.b, act_ == RELU);
    if (act_ != RELU) aten_act(cb.h_view[0]);
    for (int64_t b = 0; b < B; ++b)
      std::memcpy(cb.c + b * wc + h1, a + b * adim_, sizeof(float) * adim_);
    const float* in = cb.c;
    for (size_t k = 1; k < cl_.size(); ++k) {
      const Lin& l = cl_[k];
      gemm(false, true, B, l.out, l.in, 1.0f, in, l.in, P + l.w, l.in, 0.0f, cb.h[k], l.out);
      bias_act_par(cb.h[k], l.out, B, l.out, P + l.b, act_ == RELU);
      if (act_ != RELU) aten_act(cb.h_view[k]);
      in = cb.h[k];
    }
    const Lin& o = cout_;
    gemm(false, true, B, 1, o.in, 1.0f, in, o.in, P + o.w, o.in, 0.0f, cb.q, 1);
    const float bq = P[o.b];
    for (int64_t b = 0; b < B; ++b) cb.q[b] += bq;
  }

  // From dL/dq (gq_) down through the online critic (buffers oc_). With weight_grads: the
  // critic's gradients, and Adam + target per layer; without: only dL/da into ga_.
  void critic_backward(const float* s, bool weight_grads, const AdamCoef& c) {
    // Per layer: the input's gradient first (it reads the old weights, still in cache from
    // the forward pass), then the weight gradient, then Adam + target on that layer.
    const int64_t B = batch_, h1 = ch_[0], wc = h1 + adim_;
    const size_t nl = cl_.size();
    Net& n = cn_;
    const int64_t hl = ch_.back();
    const float* last = oc_.h[nl - 1];
    float* gcur = g1_;
    float* gnext = g2_;
    const Lin& o = cout_;
    gemm(false, false, B, hl, 1, 1.0f, gq_, 1, n.P + o.w, hl, 0.0f, gcur, hl);
    if (weight_grads) {
      colsum_par(gq_, 1, B, 1, n.G + o.b);
      wgrad_adam(n, o, gq_, last, hl, c);
    }
    act_backward_par(gcur, hl, last, hl, B, hl, act_);
    for (size_t k = nl - 1; k >= 1; --k) {
      const Lin& l = cl_[k];
      const float* in = k == 1 ? oc_.c : oc_.h[k - 1];
      if (k >= 2) {
        gemm(false, false, B, l.in, l.out, 1.0f, gcur, l.out, n.P + l.w, l.in, 0.0f, gnext,
             l.in);
      } else if (weight_grads) {  // dL/dh1: the h1 columns of W2
        gemm(false, false, B, h1, l.out, 1.0f, gcur, l.out, n.P + l.w, wc, 0.0f, gnext, h1);
      } else {  // dQ/da: the action's columns of W2; the actor step needs nothing more
        gemm(false, false, B, adim_, l.out, 1.0f, gcur, l.out, n.P + l.w + h1, wc, 0.0f, ga_,
             adim_);
        return;
      }
      if (weight_grads) {
        colsum_par(gcur, l.out, B, l.out, n.G + l.b);
        wgrad_adam(n, l, gcur, in, l.in, c);
      }
      const float* h_in = k == 1 ? oc_.c : oc_.h[k - 1];
      const int64_t w_in = k == 1 ? h1 : l.in, ld_in = k == 1 ? wc : l.in;
      act_backward_par(gnext, w_in, h_in, ld_in, B, w_in, act_);
      std::swap(gcur, gnext);
    }
    const Lin& l1 = cl_[0];  // weight_grads only: gcur is dL/dz1
    colsum_par(gcur, h1, B, h1, n.G + l1.b);
    wgrad_adam(n, l1, gcur, s, obs_, c);
  }

  // From dL/da (ga_) through the output head and the actor (buffers oa_); Adam + target per
  // layer. With the pre-activation penalty p (AgentConfig.preact_penalty) the loss has
  // p * mean_b sum_j u^2 more, u = k (o + bias): 2 p u k / B more at the head's output.
  // Returns sum_b sum_j u^2 (0 without the penalty).
  double actor_backward(const float* s, const AdamCoef& c) {
    const int64_t B = batch_;
    Net& n = an_;
    const size_t L = al_.size();
    const Lin& o = aout_;
    const float* k = k_.data_ptr<float>();
    const float pen_2_b = 2.0f * pen_ / static_cast<float>(B);
    double pen_sum = 0.0;
    for (int64_t b = 0; b < B; ++b)
      for (int64_t j = 0; j < adim_; ++j) {
        const int64_t i = b * adim_ + j;
        const float t = oa_.tanh[i];
        if (clip_) {  // inverting gradients: (1 - u) / 2 up, (u + 1) / 2 down (fast_update)
          const float u = (oa_.o[i] + n.P[o.b + j]) * k[j];
          const float g = ga_[i] * gain_[j];
          go_[i] = g * (g < 0.0f ? 1.0f - u : 1.0f + u) * 0.5f;
        } else {
          go_[i] = (ga_[i] * gain_[j]) * (1.0f - t * t);
        }
        if (pen_ > 0.0f) {  // the head's parameters are unchanged until its Adam step below
          const float u = (oa_.o[i] + n.P[o.b + j]) * k[j];
          go_[i] += pen_2_b * u * k[j];
          pen_sum += static_cast<double>(u) * u;
        }
      }
    const int64_t hl = o.in;
    float* gcur = g1_;
    float* gnext = g2_;
    gemm(false, false, B, hl, adim_, 1.0f, go_, adim_, n.P + o.w, hl, 0.0f, gcur, hl);
    colsum_par(go_, adim_, B, adim_, n.G + o.b);
    wgrad_adam(n, o, go_, oa_.h[L - 1], hl, c);
    for (size_t ii = L; ii-- > 0;) {
      const Lin& l = al_[ii];
      act_backward_par(gcur, l.out, oa_.h[ii], l.out, B, l.out, act_);
      if (ln_)
        ln_backward(gcur, oa_.z[ii], oa_.mean[ii], oa_.rstd[ii], n.P + l.gamma, n.G + l.gamma,
                    n.G + l.beta, B, l.out);
      if (ii > 0)
        gemm(false, false, B, l.in, l.out, 1.0f, gcur, l.out, n.P + l.w, l.in, 0.0f, gnext,
             l.in);
      const float* in = ii == 0 ? s : oa_.h[ii - 1];
      colsum_par(gcur, l.out, B, l.out, n.G + l.b);
      wgrad_adam(n, l, gcur, in, l.in, c);
      std::swap(gcur, gnext);
    }
    return pen_sum;
  }

  // RAII switch of the product log to this object's list
  struct Recording {
    explicit Recording(Update* u) : on(u->recording_) {
      if (on) g_log = &u->log_;
    }
    ~Recording() {
      if (on) g_log = nullptr;
    }
    bool on;
  };

 public:
  at::Tensor step_recorded(const at::Tensor& obs, const at::Tensor& action,
                           const at::Tensor& reward, const at::Tensor& next_obs,
                           const at::Tensor& terminated, int64_t actor_step,
                           int64_t critic_step) {
    Recording rec(this);
    return step(obs, action, reward, next_obs, terminated, actor_step, critic_step);
  }

 private:
  int64_t obs_, adim_;
  std::vector<int64_t> ah_, ch_;
  int act_;
  bool ln_;
  float ln_eps_, gamma_, tau_;
  double beta1_, beta2_;
  float eps_;
  Net an_, cn_;
  std::vector<Lin> al_, cl_;
  Lin aout_, cout_;
  at::Tensor k_, scale_, offset_, losses_, work_;
  std::vector<float> gain_;
  int64_t batch_ = 0;
  float* cursor_ = nullptr;
  ActorBufs ta_, oa_, fa_;
  at::Tensor fwd_work_;
  int64_t fwd_rows_ = 0;
  std::vector<at::Tensor> batch_in_;
  CriticBufs tc_, oc_;
  float *y_ = nullptr, *gq_ = nullptr, *g1_ = nullptr, *g2_ = nullptr, *ga_ = nullptr,
        *go_ = nullptr, *scratch_ = nullptr;
  int64_t scratch_threads_ = 0;
  bool keep_grads_ = false;
  float pen_ = 0.0f;  // AgentConfig.preact_penalty
  bool clip_ = false;  // AgentConfig.inverting_gradients
  bool recording_ = false;
  std::vector<Product> log_;
};

inline int64_t rounded16(int64_t n) { return (n + 15) / 16 * 16; }

// Seconds per call of one product (the floor's measurement): `reps` calls on buffers of the
// product's shape, the median of `blocks` blocks.
// `copies` > 1 cycles through that many operand sets (cold caches, for experiments).
double time_gemm(bool ta, bool tb, int64_t m, int64_t n, int64_t k, int64_t lda, int64_t ldb,
                 int64_t ldc, double beta, int64_t reps, int64_t blocks, int64_t copies = 1) {
  const int64_t ra = ta ? k : m, rb = tb ? n : k;
  const int64_t sa = rounded16(ra * lda), sb = rounded16(rb * ldb), sc = rounded16(m * ldc);
  at::Tensor A = at::randn({sa * copies}), B = at::randn({sb * copies}),
             C = at::zeros({sc * copies});
  const float* a0 = A.data_ptr<float>();
  const float* b0 = B.data_ptr<float>();
  float* c0 = C.data_ptr<float>();
  const float bt = static_cast<float>(beta);
  for (int64_t i = 0; i < std::max<int64_t>(reps / 4, 2); ++i)
    gemm(ta, tb, m, n, k, 1.0f, a0, lda, b0, ldb, bt, c0, ldc);
  std::vector<double> times;
  for (int64_t blk = 0; blk < blocks; ++blk) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int64_t i = 0; i < reps; ++i) {
      const int64_t j = i % copies;
      gemm(ta, tb, m, n, k, 1.0f, a0 + j * sa, lda, b0 + j * sb, ldb, bt, c0 + j * sc, ldc);
    }
    const auto t1 = std::chrono::steady_clock::now();
    times.push_back(std::chrono::duration<double>(t1 - t0).count() / static_cast<double>(reps));
  }
  std::sort(times.begin(), times.end());
  return times[times.size() / 2];
}

// Row-major C = op(A) op(B) through the same path as the update (for tests).

at::Tensor matmul(const at::Tensor& a, const at::Tensor& b, bool ta, bool tb) {
  TORCH_CHECK(a.is_contiguous() && b.is_contiguous() && a.scalar_type() == at::kFloat &&
              b.scalar_type() == at::kFloat && a.dim() == 2 && b.dim() == 2);
  const int64_t m = ta ? a.size(1) : a.size(0), k = ta ? a.size(0) : a.size(1);
  const int64_t n = tb ? b.size(0) : b.size(1);
  TORCH_CHECK((tb ? b.size(1) : b.size(0)) == k, "inner sizes differ");
  at::Tensor c = at::empty({m, n});
  gemm(ta, tb, m, n, k, 1.0f, a.data_ptr<float>(), a.size(1), b.data_ptr<float>(), b.size(1),
       0.0f, c.data_ptr<float>(), n);
  return c;
}

// Profiling of the native steps: set_profiling(true) zeroes and starts, profile() reads
// (steps, total s, products s, Adam + target s).
void set_profiling(bool on) {
  g_prof = Profile();
  g_prof.on = on;
}
std::tuple<int64_t, double, double, double, std::vector<double>> profile() {
  return {g_prof.steps, g_prof.total, g_prof.gemm, g_prof.adam, g_prof.per_product};
}

// n float32 zeros in their own 2 MiB-aligned block advised for transparent huge pages
// (Linux; elsewhere plain aligned memory). The tensor's storage is exactly n floats.
at::Tensor huge_zeros(int64_t n) {
  TORCH_CHECK(n > 0, "huge_zeros: n must be > 0");
  constexpr size_t kHuge = size_t(2) << 20;
  const size_t bytes = static_cast<size_t>(n) * sizeof(float);
  const size_t size = (bytes + kHuge - 1) / kHuge * kHuge;
  void* p = nullptr;
  TORCH_CHECK(posix_memalign(&p, kHuge, size) == 0, "huge_zeros: out of memory");
#ifdef MADV_HUGEPAGE
  madvise(p, size, MADV_HUGEPAGE);
#endif
  std::memset(p, 0, size);
  return at::from_blob(p, {n}, [](void* q) { std::free(q); },
                       at::TensorOptions().dtype(at::kFloat));
}

std::string gemm_backend() { return sgemm() != nullptr ? "sgemm_" : "aten"; }

// Route the products through at::mm_out instead of sgemm_ (tests: the fallback's maths).
void use_aten_gemm(bool on) {
  g_sgemm = on ? nullptr : find_sgemm();
  g_sgemm_checked = true;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "torcs-lab: the whole DDPG update in one native call";
  py::class_<Update>(m, "Update")
      .def(py::init<int64_t, int64_t, std::vector<int64_t>, std::vector<int64_t>, int64_t, bool,
                    double, std::vector<at::Tensor>, std::vector<at::Tensor>, at::Tensor,
                    at::Tensor, at::Tensor, double, double, double, double, double, double,
                    double, double>())
      .def("step", &Update::step, py::call_guard<py::gil_scoped_release>())
      .def("step_indices", &Update::step_indices, py::call_guard<py::gil_scoped_release>())
      .def("step_indices_begin", &Update::step_indices_begin,
           py::call_guard<py::gil_scoped_release>())
      .def("step_wait", &Update::step_wait, py::call_guard<py::gil_scoped_release>())
      .def("actor", &Update::actor, py::call_guard<py::gil_scoped_release>())
      .def("step_recorded", &Update::step_recorded)
      .def("set_recording", &Update::set_recording)
      .def("set_keep_grads", &Update::set_keep_grads)
      .def("set_preact_penalty", &Update::set_preact_penalty)
      .def("set_output_clip", &Update::set_output_clip)
      .def("set_learning_rates", &Update::set_learning_rates)
      .def("products", &Update::products);
  m.def("time_gemm", &time_gemm, py::arg("ta"), py::arg("tb"), py::arg("m"), py::arg("n"),
        py::arg("k"), py::arg("lda"), py::arg("ldb"), py::arg("ldc"), py::arg("beta") = 0.0,
        py::arg("reps") = 100, py::arg("blocks") = 3, py::arg("copies") = 1,
        py::call_guard<py::gil_scoped_release>());
  m.def("matmul", &matmul);
  m.def("gemm_backend", &gemm_backend);
  m.def("use_aten_gemm", &use_aten_gemm);
  m.def("adam_kernel", &adam_kernel);
  m.def("huge_zeros", &huge_zeros);
  m.def("set_profiling", &set_profiling);
  m.def("profile", &profile);
  m.attr("ABI_VERSION") = 1;
  m.attr("WGRAD_BLOCK_FLOATS") = kBlockFloats;
}
