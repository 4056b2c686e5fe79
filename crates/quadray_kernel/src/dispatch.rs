//! Kernel choice and dispatch: the [`Kernel`] a caller asks for, the [`KernelSelection`]
//! resolved for this CPU, and the batch entry points.
//!
//! Following memchr: features beyond the baseline are detected once
//! ([`KernelSelection::new`] returns `None` where the CPU lacks them), and each SIMD width
//! has a `#[target_feature]` entry point wrapping the whole batch loop, so the lane methods
//! inline into code compiled for that feature.

use std::sync::OnceLock;

use crate::packet::{HitArrays, RayArrays, ShadowCache, intersect_packet, occluded_packet};
use crate::simd::Lanes;
#[cfg(target_arch = "x86_64")]
use crate::simd::avx2::Avx2;
#[cfg(target_arch = "aarch64")]
use crate::simd::neon::Neon;
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
use crate::simd::pair::Pair;
use crate::simd::portable::Portable;
#[cfg(target_arch = "x86_64")]
use crate::simd::{avx512::Avx512, avx512x2::Avx512x2};
use crate::{HitBatch, RayBatch, Scene, TraceStats};

/// The ray kernel a caller asks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// One ray at a time (the seed's fallback kernel).
    Mono,
    /// 2x2 rays in 4 lanes (SSE, NEON): the seed's packet kernel.
    Packet4,
    /// 4x2 rays in 8 lanes (AVX2).
    Packet8,
    /// 4x4 rays in 16 lanes (AVX-512, or two AVX2 registers).
    Packet16,
    /// 8x4 rays in 32 lanes (two AVX-512 registers, or four AVX2 registers).
    Packet32,
    /// 8x8 rays in 64 lanes (four AVX-512 registers; no AVX2 or NEON build, whose eight
    /// and sixteen registers a value would not fit their register files). For small,
    /// coherent scenes: on the Zen 5 EPYC, primary rays against Packet32 in one process
    /// (three interleaved rounds), legocar 1.02-1.10x, zuk 1.02-1.03x, sibenik
    /// 1.01-1.05x, but bathroom 0.90-0.97x and kitchen 0.83-0.89x.
    Packet64,
    /// The fastest packet this CPU runs natively: Packet32 with AVX-512 (not Packet64,
    /// which loses on large interiors), Packet16 with AVX2 (whose 32 lanes need four
    /// registers a value and spill: 5-15% slower, measured on Zen 1), else Packet4.
    #[default]
    Auto,
}

impl Kernel {
    /// The packet kernels, narrowest first.
    pub const PACKETS: [Kernel; 5] = [
        Kernel::Packet4,
        Kernel::Packet8,
        Kernel::Packet16,
        Kernel::Packet32,
        Kernel::Packet64,
    ];

    /// Every kernel, in the order benchmarks list them.
    pub const ALL: [Kernel; 7] = [
        Kernel::Mono,
        Kernel::Packet4,
        Kernel::Packet8,
        Kernel::Packet16,
        Kernel::Packet32,
        Kernel::Packet64,
        Kernel::Auto,
    ];

    /// The name used on command lines and in benchmark output.
    pub fn name(&self) -> &'static str {
        match self {
            Kernel::Mono => "mono",
            Kernel::Packet4 => "packet4",
            Kernel::Packet8 => "packet8",
            Kernel::Packet16 => "packet16",
            Kernel::Packet32 => "packet32",
            Kernel::Packet64 => "packet64",
            Kernel::Auto => "auto",
        }
    }

    /// Parses a [`Kernel::name`].
    pub fn from_name(s: &str) -> Option<Kernel> {
        Kernel::ALL.into_iter().find(|k| k.name() == s)
    }

    /// The next kernel in [`Kernel::ALL`], wrapping.
    pub fn next(&self) -> Kernel {
        let i = Kernel::ALL.iter().position(|k| k == self).unwrap_or(0);
        Kernel::ALL[(i + 1) % Kernel::ALL.len()]
    }

    /// The next kernel in [`Kernel::ALL`] that this CPU runs natively (or, with scalar
    /// forced, on the portable backend), wrapping: the viewer's K key, which would
    /// otherwise stop on a width the CPU lacks and run it on the slow portable backend.
    pub fn next_runnable(&self) -> Kernel {
        self.next_where(|k| KernelSelection::new(k).is_some())
    }

    /// The next kernel in [`Kernel::ALL`] for which `runs` holds, wrapping; `self` when
    /// no other does.
    fn next_where(&self, runs: impl Fn(Kernel) -> bool) -> Kernel {
        let mut k = self.next();
        for _ in 0..Kernel::ALL.len() {
            if runs(k) {
                return k;
            }
            k = k.next();
        }
        *self
    }
}

/// The lane implementation a [`KernelSelection`] runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backend {
    /// The mono kernel (no lanes).
    Mono,
    /// Plain arrays (any CPU; the `force-scalar` path).
    Portable,
    /// SSE, 4 lanes.
    Sse,
    /// The SSE backend's 4 lanes compiled with VEX encodings, on CPUs with AVX2: the same
    /// instructions in three-operand form, which spares the register copies of SSE's
    /// two-operand form (Zen 1, one thread: packet4 primary +5-7%, shadows +6-11%).
    SseVex,
    /// The SSE backend's 4 lanes compiled for AVX-512VL, on CPUs with AVX-512: the same
    /// operations in EVEX encoding, whose mask registers take the compares and blends of
    /// the closest-hit walk (Zen 4, one worker, frame-by-frame pairs against `SseVex`:
    /// packet4 primary rays 3.5-6% faster). Any-hit packets stay in VEX encoding, which
    /// was 0-3.6% faster for them.
    SseEvex,
    /// NEON: 4 lanes, or 8 and 16 in two and four registers.
    Neon,
    /// AVX2: 8 lanes, or 16 and 32 in two and four registers.
    Avx2,
    /// AVX-512F, 16 lanes.
    Avx512,
}

impl Backend {
    /// Lower-case name for output.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Mono => "scalar",
            Backend::Portable => "portable",
            Backend::Sse => "sse2",
            Backend::SseVex => "sse-vex",
            Backend::SseEvex => "sse-evex",
            Backend::Neon => "neon",
            Backend::Avx2 => "avx2",
            Backend::Avx512 => "avx512f",
        }
    }
}

/// SIMD features found on this CPU (detected once).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CpuFeatures {
    /// AVX2 present.
    pub avx2: bool,
    /// AVX-512F present.
    pub avx512f: bool,
    /// AVX-512VL present (AVX-512 instructions on 128- and 256-bit registers).
    pub avx512vl: bool,
}

/// Detects the CPU's features once.
pub fn cpu_features() -> CpuFeatures {
    static F: OnceLock<CpuFeatures> = OnceLock::new();
    *F.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            CpuFeatures {
                avx2: is_x86_feature_detected!("avx2"),
                avx512f: is_x86_feature_detected!("avx512f"),
                avx512vl: is_x86_feature_detected!("avx512vl"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            CpuFeatures {
                avx2: false,
                avx512f: false,
                avx512vl: false,
            }
        }
    })
}

/// True when the `force-scalar` feature is on or `QUADRAY_FORCE_SCALAR=1` is set: every
/// packet width then runs on the portable backend.
pub fn scalar_forced() -> bool {
    static F: OnceLock<bool> = OnceLock::new();
    *F.get_or_init(|| {
        cfg!(feature = "force-scalar")
            || std::env::var("QUADRAY_FORCE_SCALAR").is_ok_and(|v| v == "1")
    })
}

/// True when the native lane backend `backend` runs `kernel`'s width on this CPU.
fn runs(backend: Backend, kernel: Kernel) -> bool {
    use Kernel::*;
    let f = cpu_features();
    match backend {
        // Not lane backends of the CPU: `KernelSelection` picks them without asking.
        Backend::Mono | Backend::Portable => false,
        Backend::Sse => kernel == Packet4 && cfg!(target_arch = "x86_64"),
        Backend::SseVex => kernel == Packet4 && f.avx2,
        Backend::SseEvex => kernel == Packet4 && f.avx2 && f.avx512f && f.avx512vl,
        // NEON is baseline on aarch64; its 32 registers hold the wider packets.
        Backend::Neon => {
            matches!(kernel, Packet4 | Packet8 | Packet16) && cfg!(target_arch = "aarch64")
        }
        Backend::Avx2 => matches!(kernel, Packet8 | Packet16 | Packet32) && f.avx2,
        Backend::Avx512 => matches!(kernel, Packet16 | Packet32 | Packet64) && f.avx512f,
    }
}

/// A kernel resolved for this CPU: a width and the backend that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct KernelSelection {
    kernel: Kernel,
    backend: Backend,
}

impl KernelSelection {
    /// The native backend for `kernel` on this CPU; `None` when the CPU lacks the SIMD
    /// unit for that width: on x86_64, Packet8 to Packet32 need AVX2 (Packet16 and Packet32
    /// run on AVX-512F where present) and Packet64 needs AVX-512F; on aarch64, NEON runs
    /// Packet4 to Packet16. `Auto` always resolves.
    /// With scalar forced (see [`scalar_forced`]) every width runs on the portable backend.
    pub fn new(kernel: Kernel) -> Option<KernelSelection> {
        let f = cpu_features();
        let kernel = match kernel {
            Kernel::Auto if f.avx512f => Kernel::Packet32,
            Kernel::Auto if f.avx2 => Kernel::Packet16,
            Kernel::Auto => Kernel::Packet4,
            k => k,
        };
        if kernel == Kernel::Mono {
            return Some(KernelSelection {
                kernel,
                backend: Backend::Mono,
            });
        }
        if scalar_forced() {
            return Some(Self::portable(kernel));
        }
        // The preferred backend that runs this width here. Packet4 always has one: the
        // portable backend on targets with neither SSE nor NEON.
        Self::NATIVE
            .into_iter()
            .find(|&b| runs(b, kernel))
            .or((kernel == Kernel::Packet4).then_some(Backend::Portable))
            .map(|backend| KernelSelection { kernel, backend })
    }

    /// Native backends, most preferred first.
    const NATIVE: [Backend; 6] = [
        Backend::Avx512,
        Backend::Avx2,
        Backend::SseEvex,
        Backend::SseVex,
        Backend::Sse,
        Backend::Neon,
    ];

    /// Every backend this CPU runs `kernel` on: the one [`KernelSelection::new`] picks
    /// first, then the other native ones, then the portable one, for tests that check each
    /// against the others. `Auto` resolves first; `Mono` gives the mono kernel alone, and
    /// with scalar forced every width gives the portable backend alone.
    pub fn every_backend(kernel: Kernel) -> Vec<KernelSelection> {
        let Some(first) = Self::new(kernel) else {
            return vec![Self::portable(kernel)];
        };
        let kernel = first.kernel;
        if kernel == Kernel::Mono || first.backend == Backend::Portable {
            return vec![first];
        }
        let mut out = vec![first];
        for backend in Self::NATIVE {
            if backend != first.backend && runs(backend, kernel) {
                out.push(KernelSelection { kernel, backend });
            }
        }
        out.push(Self::portable(kernel));
        out
    }

    /// `kernel` on the portable backend (any CPU): the reference the SIMD backends are
    /// checked against. `Auto` becomes `Packet4`.
    pub fn portable(kernel: Kernel) -> KernelSelection {
        match kernel {
            Kernel::Mono => KernelSelection {
                kernel,
                backend: Backend::Mono,
            },
            Kernel::Auto => KernelSelection {
                kernel: Kernel::Packet4,
                backend: Backend::Portable,
            },
            k => KernelSelection {
                kernel: k,
                backend: Backend::Portable,
            },
        }
    }

    /// The best kernel this CPU has.
    pub fn auto() -> KernelSelection {
        Self::new(Kernel::Auto).unwrap_or(KernelSelection {
            kernel: Kernel::Packet4,
            backend: Backend::Portable,
        })
    }

    /// The resolved width (never `Auto`).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }
    /// The backend.
    pub fn backend(&self) -> Backend {
        self.backend
    }
    /// Rays per packet (1 for mono).
    pub fn lanes(&self) -> usize {
        match self.kernel {
            Kernel::Mono => 1,
            Kernel::Packet4 | Kernel::Auto => 4,
            Kernel::Packet8 => 8,
            Kernel::Packet16 => 16,
            Kernel::Packet32 => 32,
            Kernel::Packet64 => 64,
        }
    }
    /// Pixel footprint `(w, h)` of one packet: 1x1, 2x2, 4x2, 4x4, 8x4 or 8x8.
    pub fn footprint(&self) -> (u32, u32) {
        match self.lanes() {
            1 => (1, 1),
            4 => (2, 2),
            8 => (4, 2),
            16 => (4, 4),
            32 => (8, 4),
            _ => (8, 8),
        }
    }
}

/// Closest hits of every ray of `rays` into `hits` (resized to match). Packet kernels take
/// each run of [`KernelSelection::lanes`] consecutive rays as one packet.
pub fn intersect_batch(
    sel: KernelSelection,
    scene: &Scene,
    rays: &RayBatch,
    hits: &mut HitBatch,
) -> TraceStats {
    if hits.len() != rays.len() {
        hits.resize(rays.len());
    }
    let mut stats = TraceStats::default();
    match (sel.backend, sel.lanes()) {
        (Backend::Mono, _) => {
            // Through arrays cut once: fetched field by field with a bounds check each,
            // each ray and its hit took about 60 of mono's ~670 instructions a ray on zuk
            // (callgrind).
            let n = rays.len();
            let (r, mut h) = (RayArrays::first(rays, n), HitArrays::first(hits, n));
            for i in 0..n {
                let ray = r.ray(i);
                let hit = if ray.is_traceable() {
                    stats.rays += 1;
                    scene.intersect_traceable(&ray)
                } else {
                    crate::Hit::MISS
                };
                h.set(i, &hit);
            }
        }
        #[cfg(target_arch = "x86_64")]
        (Backend::Sse, _) => intersect_loop::<crate::simd::sse::Sse>(scene, rays, hits, &mut stats),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a selection with the SSE-VEX backend is only made after detecting AVX2.
        (Backend::SseVex, _) => unsafe {
            intersect_avx2::<crate::simd::sse::Sse>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a selection with the SSE-EVEX backend is only made after detecting AVX2,
        // AVX-512F and AVX-512VL.
        (Backend::SseEvex, _) => unsafe {
            intersect_evex::<crate::simd::sse::Sse>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a selection with the AVX2 backend is only made after detecting AVX2.
        (Backend::Avx2, 8) => unsafe { intersect_avx2::<Avx2>(scene, rays, hits, &mut stats) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx2, 16) => unsafe {
            intersect_avx2::<Pair<Avx2>>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx2, _) => unsafe {
            intersect_avx2::<Pair<Pair<Avx2>>>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a selection with the AVX-512 backend is only made after detecting AVX-512F.
        (Backend::Avx512, 32) => unsafe {
            intersect_avx512::<Avx512x2>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx512, 64) => unsafe {
            intersect_avx512::<Pair<Avx512x2>>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx512, _) => unsafe {
            intersect_avx512::<Avx512>(scene, rays, hits, &mut stats)
        },
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, 4) => intersect_loop::<Neon>(scene, rays, hits, &mut stats),
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, 8) => intersect_loop::<Pair<Neon>>(scene, rays, hits, &mut stats),
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, _) => intersect_loop::<Pair<Pair<Neon>>>(scene, rays, hits, &mut stats),
        (_, 4) => intersect_loop::<Portable<4>>(scene, rays, hits, &mut stats),
        (_, 8) => intersect_loop::<Portable<8>>(scene, rays, hits, &mut stats),
        (_, 16) => intersect_loop::<Portable<16>>(scene, rays, hits, &mut stats),
        (_, 32) => intersect_loop::<Portable<32>>(scene, rays, hits, &mut stats),
        (_, _) => intersect_loop::<Portable<64>>(scene, rays, hits, &mut stats),
    }
    stats
}

/// Occlusion of every ray of `rays` into `out` (resized to match).
pub fn occluded_batch(
    sel: KernelSelection,
    scene: &Scene,
    rays: &RayBatch,
    out: &mut Vec<bool>,
) -> TraceStats {
    occluded_batch_first(sel, scene, rays, rays.len(), out)
}

/// Occlusion of the first `n` rays of `rays` (rounded up to a multiple of
/// [`RayBatch::ALIGN`], at most its length) into `out` (resized to that count).
pub fn occluded_batch_first(
    sel: KernelSelection,
    scene: &Scene,
    rays: &RayBatch,
    n: usize,
    out: &mut Vec<bool>,
) -> TraceStats {
    let n = (n.div_ceil(RayBatch::ALIGN) * RayBatch::ALIGN).min(rays.len());
    out.clear();
    out.resize(n, false);
    let mut stats = TraceStats::default();
    match (sel.backend, sel.lanes()) {
        (Backend::Mono, _) => {
            let r = RayArrays::first(rays, n);
            for (i, o) in out.iter_mut().enumerate() {
                let ray = r.ray(i);
                *o = ray.is_traceable() && {
                    stats.rays += 1;
                    scene.occluded_traceable(&ray)
                };
            }
        }
        #[cfg(target_arch = "x86_64")]
        (Backend::Sse, _) => occluded_loop::<crate::simd::sse::Sse>(scene, rays, out, &mut stats),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: both are made only after detecting AVX2. SSE-EVEX's any-hit packets run
        // the VEX build too (see `Backend::SseEvex`).
        (Backend::SseVex | Backend::SseEvex, _) => unsafe {
            occluded_avx2::<crate::simd::sse::Sse>(scene, rays, out, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: made only after detecting AVX2.
        (Backend::Avx2, 8) => unsafe { occluded_avx2::<Avx2>(scene, rays, out, &mut stats) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx2, 16) => unsafe { occluded_avx2::<Pair<Avx2>>(scene, rays, out, &mut stats) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx2, _) => unsafe {
            occluded_avx2::<Pair<Pair<Avx2>>>(scene, rays, out, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: made only after detecting AVX-512F.
        (Backend::Avx512, 32) => unsafe {
            occluded_avx512::<Avx512x2>(scene, rays, out, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx512, 64) => unsafe {
            occluded_avx512::<Pair<Avx512x2>>(scene, rays, out, &mut stats)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Backend::Avx512, _) => unsafe { occluded_avx512::<Avx512>(scene, rays, out, &mut stats) },
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, 4) => occluded_loop::<Neon>(scene, rays, out, &mut stats),
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, 8) => occluded_loop::<Pair<Neon>>(scene, rays, out, &mut stats),
        #[cfg(target_arch = "aarch64")]
        (Backend::Neon, _) => occluded_loop::<Pair<Pair<Neon>>>(scene, rays, out, &mut stats),
        (_, 4) => occluded_loop::<Portable<4>>(scene, rays, out, &mut stats),
        (_, 8) => occluded_loop::<Portable<8>>(scene, rays, out, &mut stats),
        (_, 16) => occluded_loop::<Portable<16>>(scene, rays, out, &mut stats),
        (_, 32) => occluded_loop::<Portable<32>>(scene, rays, out, &mut stats),
        (_, _) => occluded_loop::<Portable<64>>(scene, rays, out, &mut stats),
    }
    stats
}

#[inline(always)]
fn intersect_loop<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    hits: &mut HitBatch,
    stats: &mut TraceStats,
) {
    debug_assert!(rays.len().is_multiple_of(L::N));
    let arrays = RayArrays::first(rays, rays.len());
    let mut out = HitArrays::first(hits, rays.len());
    let mut base = 0;
    while base + L::N <= rays.len() {
        intersect_packet::<L>(scene, &arrays, base, &mut out, stats);
        base += L::N;
    }
}

#[inline(always)]
fn occluded_loop<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    out: &mut [bool],
    stats: &mut TraceStats,
) {
    debug_assert!(out.len().is_multiple_of(L::N) && out.len() <= rays.len());
    let mut cache = ShadowCache::new();
    let arrays = RayArrays::first(rays, out.len());
    let mut base = 0;
    while base + L::N <= out.len() {
        occluded_packet::<L>(scene, &arrays, base, out, stats, &mut cache);
        base += L::N;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn intersect_avx2<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    hits: &mut HitBatch,
    stats: &mut TraceStats,
) {
    intersect_loop::<L>(scene, rays, hits, stats)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn occluded_avx2<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    out: &mut [bool],
    stats: &mut TraceStats,
) {
    occluded_loop::<L>(scene, rays, out, stats)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512vl")]
unsafe fn intersect_evex<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    hits: &mut HitBatch,
    stats: &mut TraceStats,
) {
    intersect_loop::<L>(scene, rays, hits, stats)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn intersect_avx512<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    hits: &mut HitBatch,
    stats: &mut TraceStats,
) {
    intersect_loop::<L>(scene, rays, hits, stats)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn occluded_avx512<L: Lanes>(
    scene: &Scene,
    rays: &RayBatch,
    out: &mut [bool],
    stats: &mut TraceStats,
) {
    occluded_loop::<L>(scene, rays, out, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn next_runnable_visits_every_runnable_kernel_and_only_those() {
        let runnable: Vec<Kernel> = Kernel::ALL
            .into_iter()
            .filter(|&k| KernelSelection::new(k).is_some())
            .collect();
        // Mono, Packet4 and Auto run everywhere, so the cycle is never empty.
        assert!(runnable.len() >= 3, "{runnable:?}");
        let mut seen = Vec::new();
        let mut k = Kernel::Mono;
        for _ in 0..runnable.len() {
            k = k.next_runnable();
            assert!(
                KernelSelection::new(k).is_some(),
                "{k:?} is not runnable here"
            );
            seen.push(k);
        }
        assert_eq!(k, Kernel::Mono, "one lap ends where it began");
        seen.sort_by_key(|k| Kernel::ALL.iter().position(|a| a == k));
        assert_eq!(seen, runnable, "every runnable kernel once a lap");
    }

    #[test]
    fn next_where_skips_the_kernels_a_cpu_lacks() {
        // As if this CPU lacked packet8, packet32 and packet64.
        let runs = |k: Kernel| !matches!(k, Kernel::Packet8 | Kernel::Packet32 | Kernel::Packet64);
        let lap: Vec<Kernel> = std::iter::successors(Some(Kernel::Mono), |k| {
            Some(k.next_where(runs)).filter(|&n| n != Kernel::Mono)
        })
        .collect();
        assert_eq!(
            lap,
            [
                Kernel::Mono,
                Kernel::Packet4,
                Kernel::Packet16,
                Kernel::Auto
            ]
        );
        assert_eq!(Kernel::Packet8.next_where(runs), Kernel::Packet16);
        assert_eq!(
            Kernel::Packet4.next_where(|k| k == Kernel::Packet4),
            Kernel::Packet4
        );
    }
}
