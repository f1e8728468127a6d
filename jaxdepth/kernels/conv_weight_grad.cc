// The kernel gradient of a 2-D convolution in Flax's layouts (input NHWC, kernel HWIO), as an
// XLA FFI custom call on the CPU (jaxdepth.kernels builds and registers it).
//
//   dw[a, b, c, o] = sum over n, i, j of x[n, i * sh + a - pt, j * sw + b - pl, c] g[n, i, j, o]
//
// x is the input (B, H, W, C), zero-padded by pt rows at the top and pl columns at the left
// (and as much at the bottom / right as the output needs; taps in the padding are skipped,
// nothing is copied), g the output gradient (B, Ho, Wo, O), dw the result (KH, KW, C, O);
// O must be a multiple of 16. The output pixels are cut into fixed parts (their number is an
// attribute, so the result does not depend on thread timing); each part sums its pixels into
// its own buffer, and the buffers are added in part order. Within
// a part, pixels are taken in blocks of ~256 (one row segment, or several short rows), and
// for each block every (tap, channel tile, output tile) accumulates in registers: a tile of
// MR input channels x 16 NV output channels, i.e. MR x NV 16-float vectors.
#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

typedef float v16 __attribute__((vector_size(64)));

inline v16 load16(const float* p) { v16 v; std::memcpy(&v, p, sizeof v); return v; }
inline void store16(float* p, v16 v) { std::memcpy(p, &v, sizeof v); }

struct Shape {
  int64_t B, H, W, C, Ho, Wo, O, KH, KW, SH, SW, PT, PL;
};

// A block of output pixels: rows [r0, r1) of the B * Ho output rows, columns [j0, j1).
struct Block { int64_t r0, r1, j0, j1; };

// acc += sum over the block's pixels p of x_p[c .. c + MR) (outer) g_p[o .. o + 16 NV), for
// tap (a, b); [jlo, jhi) are the block's columns whose tap lies inside the input (not in
// the zero padding), rows whose tap lies in the padding are skipped. With `first`, the tile
// starts from zero instead of dw (no memset, no read of dw).
template <int MR, int NV>
void tile(const Shape& s, const float* x, const float* g, const Block& blk, int64_t a,
          int64_t b, int64_t jlo, int64_t jhi, int64_t c, int64_t o, float* dw, bool first) {
  v16 acc[MR][NV];
  for (int m = 0; m < MR; ++m)
    for (int v = 0; v < NV; ++v) acc[m][v] = first ? v16{} : load16(dw + m * s.O + 16 * v);
  const int64_t xs = s.SW * s.C;
  for (int64_t r = blk.r0; r < blk.r1; ++r) {
    const int64_t n = r / s.Ho, i = r % s.Ho;
    const int64_t ih = i * s.SH + a - s.PT;
    if (ih < 0 || ih >= s.H) continue;
    const float* xr = x + ((n * s.H + ih) * s.W + jlo * s.SW + b - s.PL) * s.C + c;
    const float* gr = g + ((n * s.Ho + i) * s.Wo + jlo) * s.O + o;
    for (int64_t j = 0; j < jhi - jlo; ++j) {
      const float* xj = xr + j * xs;
      const float* gj = gr + j * s.O;
      v16 gv[NV];
      for (int v = 0; v < NV; ++v) gv[v] = load16(gj + 16 * v);
      for (int m = 0; m < MR; ++m) {
        const float xv = xj[m];
        for (int v = 0; v < NV; ++v) acc[m][v] += xv * gv[v];
      }
    }
  }
  for (int m = 0; m < MR; ++m)
    for (int v = 0; v < NV; ++v) store16(dw + m * s.O + 16 * v, acc[m][v]);
}

// Channels [c, C) of one tap and output tile, MR at a time, the rest 8 / 4 / 2 / 1 at a time.
template <int MR, int NV>
void channel_tiles(const Shape& s, const float* x, const float* g, const Block& blk, int64_t a,
                   int64_t b, int64_t jlo, int64_t jhi, int64_t c, int64_t o, float* dt,
                   bool first) {
  for (; c + MR <= s.C; c += MR)
    tile<MR, NV>(s, x, g, blk, a, b, jlo, jhi, c, o, dt + c * s.O + o, first);
  if constexpr (MR > 1)
    channel_tiles<MR / 2, NV>(s, x, g, blk, a, b, jlo, jhi, c, o, dt, first);
}

template <int MR, int NV>
void block_all_tiles(const Shape& s, const float* x, const float* g, const Block& blk,
                     float* dw, bool first) {
  const int64_t ow = 16 * NV;
  for (int64_t t = 0; t < s.KH * s.KW; ++t) {
    const int64_t a = t / s.KW, b = t % s.KW;
    // columns j with 0 <= j * SW + b - PL < W
    const int64_t lo = s.PL - b > 0 ? (s.PL - b + s.SW - 1) / s.SW : 0;
    const int64_t hi = s.W - 1 + s.PL - b >= 0 ? (s.W - 1 + s.PL - b) / s.SW + 1 : 0;
    const int64_t jlo = std::max(blk.j0, lo), jhi = std::max(jlo, std::min(blk.j1, hi));
    float* dt = dw + t * s.C * s.O;
    for (int64_t o = 0; o + ow <= s.O; o += ow)
      channel_tiles<MR, NV>(s, x, g, blk, a, b, jlo, jhi, 0, o, dt, first);
    for (int64_t o = (s.O / ow) * ow; o < s.O; o += 16)
      channel_tiles<16, 1>(s, x, g, blk, a, b, jlo, jhi, 0, o, dt, first);
  }
}

void run_block(const Shape& s, const float* x, const float* g, const Block& blk, float* dw,
               bool first) {
  if (s.O % 32 == 0) block_all_tiles<8, 2>(s, x, g, blk, dw, first);
  else block_all_tiles<16, 1>(s, x, g, blk, dw, first);
}

// The blocks of output rows [r0, r1): ~kPixels pixels each.
std::vector<Block> blocks(const Shape& s, int64_t r0, int64_t r1) {
  constexpr int64_t kPixels = 256;
  std::vector<Block> out;
  if (s.Wo >= kPixels) {
    for (int64_t r = r0; r < r1; ++r)
      for (int64_t j = 0; j < s.Wo; j += kPixels)
        out.push_back({r, r + 1, j, std::min(s.Wo, j + kPixels)});
  } else {
    const int64_t rows = std::max<int64_t>(1, kPixels / s.Wo);
    for (int64_t r = r0; r < r1; r += rows) out.push_back({r, std::min(r1, r + rows), 0, s.Wo});
  }
  return out;
}

void part_sum(const Shape& s, const float* x, const float* g, int64_t r0, int64_t r1,
              float* dw) {
  bool first = true;
  for (const Block& blk : blocks(s, r0, r1)) {
    run_block(s, x, g, blk, dw, first);
    first = false;
  }
  if (first) std::memset(dw, 0, sizeof(float) * s.KH * s.KW * s.C * s.O);   // no pixels
}

// Work shared between the calling thread and the pool's threads: each takes the next
// unclaimed part; the caller then sleeps until the parts that others claimed (and are
// running) are done. A pool thread that starts after every part is claimed does nothing, so
// the caller never waits for a thread that is busy elsewhere.
struct Work {
  Shape s;
  const float* x;
  const float* g;
  int64_t parts;
  std::vector<std::unique_ptr<float[]>> bufs;   // parts 1.. (part 0 sums into the result)
  float* out;
  std::atomic<int64_t> next{0};
  int64_t done = 0;
  std::mutex mu;
  std::condition_variable cv;

  float* buffer(int64_t p) { return p == 0 ? out : bufs[p - 1].get(); }
  void drain() {
    for (int64_t p; (p = next.fetch_add(1)) < parts;) {
      const int64_t rows = s.B * s.Ho;
      part_sum(s, x, g, rows * p / parts, rows * (p + 1) / parts, buffer(p));
      std::lock_guard<std::mutex> lock(mu);
      if (++done == parts) cv.notify_all();
    }
  }
  void wait() {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [this] { return done == parts; });
  }
};

ffi::Error ConvWeightGradImpl(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x,
                              ffi::Buffer<ffi::F32> g, ffi::ResultBuffer<ffi::F32> dw,
                              int64_t sh, int64_t sw, int64_t pt, int64_t pl,
                              int64_t parts) {
  auto xd = x.dimensions();
  auto gd = g.dimensions();
  auto wd = dw->dimensions();
  if (xd.size() != 4 || gd.size() != 4 || wd.size() != 4)
    return ffi::Error::InvalidArgument("conv_weight_grad: operands must have rank 4");
  Shape s{xd[0], xd[1], xd[2], xd[3], gd[1], gd[2], gd[3], wd[0], wd[1], sh, sw, pt, pl};
  if (s.O % 16 != 0 || wd[2] != s.C || wd[3] != s.O || gd[0] != s.B || sh < 1 || sw < 1 ||
      pt < 0 || pl < 0 || pt >= s.KH || pl >= s.KW)
    return ffi::Error::InvalidArgument("conv_weight_grad: inconsistent shapes");
  const int64_t rows = s.B * s.Ho;
  parts = std::max<int64_t>(1, std::min(parts, rows));
  auto work = std::make_shared<Work>();
  work->s = s;
  work->x = x.typed_data();
  work->g = g.typed_data();
  work->parts = parts;
  work->out = dw->typed_data();
  const int64_t size = s.KH * s.KW * s.C * s.O;
  for (int64_t p = 1; p < parts; ++p) work->bufs.emplace_back(new float[size]);
  const int64_t helpers = std::min<int64_t>(parts - 1, pool.num_threads());
  for (int64_t h = 0; h < helpers; ++h) pool.Schedule([work] { work->drain(); });
  work->drain();
  work->wait();
  float* out = work->out;
  for (int64_t p = 1; p < parts; ++p) {
    const float* b = work->bufs[p - 1].get();
    for (int64_t k = 0; k < size; ++k) out[k] += b[k];
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxdepthConvWeightGrad, ConvWeightGradImpl,
    ffi::Ffi::Bind()
        .Ctx<ffi::ThreadPool>()
        .Arg<ffi::Buffer<ffi::F32>>()
        .Arg<ffi::Buffer<ffi::F32>>()
        .Ret<ffi::Buffer<ffi::F32>>()
        .Attr<int64_t>("sh")
        .Attr<int64_t>("sw")
        .Attr<int64_t>("pt")
        .Attr<int64_t>("pl")
        .Attr<int64_t>("parts"));
