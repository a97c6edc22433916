//! The monomer–monomer contact law of the step pass on `LANES` contacts at once: the
//! SIMD twin of [`super::pair_contact`] (docs/physics.md §3–5, step 3 of §8); and the
//! quaternion steps of the predictor (`Q::from_rotation_vector`, `then_after`,
//! `normalized`) that `cpu::Predict` runs on `LANES` particles.
//!
//! Floating-point policy (ARCHITECTURE.md, "Vectorised contact pass"): every lane does
//! the scalar law's operations on the same operands in the same order — IEEE `+ − × ÷`
//! and `sqrt`, correctly rounded on every x86-64 path, never fused into FMA (Rust does
//! not contract) and no reassociation (nothing here is a reduction across lanes). Where
//! the scalar law branches, a lane computes both sides and selects the one the scalar
//! law takes, bit for bit; the Newton solve runs until every lane has stopped, a lane
//! that stopped keeping its value. The losses are added to the books lane by lane in
//! contact order, as the scalar pass adds them. So a contact gets the same bits on the
//! scalar path, the generic (SSE2) build of this code, AVX2 and AVX-512
//! (the tests in `cpu/tests.rs` check it on random contacts and predictor states,
//! `kernel/tests/simd.rs` on whole runs, `tests/cli.rs` through `BOUNCEMAP_SIMD`).
//!
//! A contact that breaks is handed back to the scalar law (its potentials need the
//! cold-start solve; breaks are rare), so its lane here is computed and discarded.

use super::{Contact, ContactOut};
use crate::jkr::{DELTA_RATIO_BREAK, NEWTON_MAX_STEPS, Y_BREAK};
use crate::material::ContactConstants;
use crate::math::{Quat, V3};
use crate::model::{Damping, Law, Model};
use std::marker::PhantomData;
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// A lane's number: f64 (the reference law) or f32 (the contact math of the `mixed`
/// precision, docs/gpu.md's definition: positions and the distance in f64, the rest of
/// the contact in f32, the books in f64).
pub(crate) trait Real:
    Copy
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Into<f64>
{
    /// The lane's bits: all ones (true) or zero (false) in a mask.
    type Bits: Copy + Default + BitAnd<Output = Self::Bits> + BitOr<Output = Self::Bits> + Not<Output = Self::Bits> + Eq;
    const TRUE: Self::Bits;
    /// The nearest value (f32: rounded to nearest).
    fn of(v: f64) -> Self;
    /// A mask lane's top bit, 0 or 1.
    fn top_bit(b: Self::Bits) -> u32;
}

impl Real for f64 {
    type Bits = u64;
    const TRUE: u64 = u64::MAX;
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn top_bit(b: u64) -> u32 {
        (b >> 63) as u32
    }
}

impl Real for f32 {
    type Bits = u32;
    const TRUE: u32 = u32::MAX;
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
    #[inline(always)]
    fn top_bit(b: u32) -> u32 {
        b >> 31
    }
}

/// Lanes of `A`'s numbers, and of its masks, as arrays.
type Ln<A, const N: usize> = [<A as Arch<N>>::E; N];
type Mk<A, const N: usize> = [<<A as Arch<N>>::E as Real>::Bits; N];

/// How a lane operation is done: the plain loop on arrays (which the compiler
/// vectorises as it can), or AVX2 / AVX-512 instructions on registers that do exactly the
/// IEEE operation of each lane (`vaddpd`, `vmulpd`, `vdivpd`, `vsqrtpd`, ordered quiet
/// compares, blends, sign flips by xor; their `ps` twins for f32). Only these go through
/// the trait; the rest of the law is the same code for every `Arch`, and `E` says whether
/// its lanes are f64 or f32.
///
/// The lanes live in `L` (an array, or the registers themselves: two ymm of f64 on AVX2,
/// one zmm on AVX-512) and masks in `K` (AVX-512: a mask register), so the law's values
/// stay in registers between operations rather than going through memory at each one.
pub(crate) trait Arch<const N: usize>: Copy {
    type E: Real;
    /// `N` numbers as this path holds them.
    type L: Copy;
    /// A lane mask as this path holds it.
    type K: Copy;
    fn lanes(v: Self::L) -> Ln<Self, N>;
    fn of_lanes(a: Ln<Self, N>) -> Self::L;
    fn splat(v: Self::E) -> Self::L;
    fn add(a: Self::L, b: Self::L) -> Self::L;
    fn sub(a: Self::L, b: Self::L) -> Self::L;
    fn mul(a: Self::L, b: Self::L) -> Self::L;
    fn div(a: Self::L, b: Self::L) -> Self::L;
    fn sqrt(a: Self::L) -> Self::L;
    /// `-a`: the sign bit flipped, as Rust's negation.
    fn neg(a: Self::L) -> Self::L;
    /// The sign bit cleared, as `f64::abs`.
    fn abs(a: Self::L) -> Self::L;
    /// Set where a < b (false for NaN, as Rust's `<`).
    fn lt(a: Self::L, b: Self::L) -> Self::K;
    fn ge(a: Self::L, b: Self::L) -> Self::K;
    fn eq(a: Self::L, b: Self::L) -> Self::K;
    /// `a` where the mask is set, `b` where it is not (bit for bit).
    fn select(m: Self::K, a: Self::L, b: Self::L) -> Self::L;
    fn none() -> Self::K;
    fn and(a: Self::K, b: Self::K) -> Self::K;
    fn or(a: Self::K, b: Self::K) -> Self::K;
    fn not(a: Self::K) -> Self::K;
    /// Bit l set where lane l is.
    fn bits(m: Self::K) -> u32;
    /// `W` lane sets from `N` rows of `W` consecutive f64 (`W` is 3 or 4): lane l of
    /// set k is `*p[l].add(k)`, rounded to `E`. The transposition of a batch's particles
    /// or contacts into lanes: the AVX2 and AVX-512 paths do it with whole-row loads and
    /// shuffles, not a scalar load and store per number. The same values on every path.
    ///
    /// # Safety
    /// Each `p[l]` is valid for reading `W` f64.
    #[inline(always)]
    unsafe fn load_rows<const W: usize>(p: [*const f64; N]) -> [Self::L; W] {
        // SAFETY: the caller's.
        std::array::from_fn(|k| Self::of_lanes(std::array::from_fn(|l| Self::E::of(unsafe { *p[l].add(k) }))))
    }
    /// The inverse of [`Arch::load_rows`]: `*p[l].add(k) = v[k][l]` (exact, as f64).
    ///
    /// # Safety
    /// Each `p[l]` is valid for writing `W` f64, and no two rows overlap.
    #[inline(always)]
    unsafe fn store_rows<const W: usize>(p: [*mut f64; N], v: [Self::L; W]) {
        let v = v.map(Self::lanes);
        for (l, &row) in p.iter().enumerate() {
            for (k, set) in v.iter().enumerate() {
                // SAFETY: the caller's.
                unsafe { *row.add(k) = set[l].into() };
            }
        }
    }
}

/// The plain loops on arrays of `$e`: the generic build, and any target.
macro_rules! plain_arch {
    ($name:ident, $e:ty) => {
        impl<const N: usize> Arch<N> for $name {
            type E = $e;
            type L = [$e; N];
            type K = Mk<$name, N>;
            #[inline(always)]
            fn lanes(v: Self::L) -> Ln<Self, N> {
                v
            }
            #[inline(always)]
            fn of_lanes(a: Ln<Self, N>) -> Self::L {
                a
            }
            #[inline(always)]
            fn splat(v: $e) -> Self::L {
                [v; N]
            }
            #[inline(always)]
            fn add(a: Self::L, b: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l] + b[l])
            }
            #[inline(always)]
            fn sub(a: Self::L, b: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l] - b[l])
            }
            #[inline(always)]
            fn mul(a: Self::L, b: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l] * b[l])
            }
            #[inline(always)]
            fn div(a: Self::L, b: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l] / b[l])
            }
            #[inline(always)]
            fn sqrt(a: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l].sqrt())
            }
            #[inline(always)]
            fn neg(a: Self::L) -> Self::L {
                std::array::from_fn(|l| -a[l])
            }
            #[inline(always)]
            fn abs(a: Self::L) -> Self::L {
                std::array::from_fn(|l| a[l].abs())
            }
            #[inline(always)]
            fn lt(a: Self::L, b: Self::L) -> Self::K {
                std::array::from_fn(|l| if a[l] < b[l] { <$e as Real>::TRUE } else { 0 })
            }
            #[inline(always)]
            fn ge(a: Self::L, b: Self::L) -> Self::K {
                std::array::from_fn(|l| if a[l] >= b[l] { <$e as Real>::TRUE } else { 0 })
            }
            #[inline(always)]
            fn eq(a: Self::L, b: Self::L) -> Self::K {
                std::array::from_fn(|l| if a[l] == b[l] { <$e as Real>::TRUE } else { 0 })
            }
            #[inline(always)]
            fn select(m: Self::K, a: Self::L, b: Self::L) -> Self::L {
                std::array::from_fn(|l| <$e>::from_bits((a[l].to_bits() & m[l]) | (b[l].to_bits() & !m[l])))
            }
            #[inline(always)]
            fn none() -> Self::K {
                [0; N]
            }
            #[inline(always)]
            fn and(a: Self::K, b: Self::K) -> Self::K {
                std::array::from_fn(|l| a[l] & b[l])
            }
            #[inline(always)]
            fn or(a: Self::K, b: Self::K) -> Self::K {
                std::array::from_fn(|l| a[l] | b[l])
            }
            #[inline(always)]
            fn not(a: Self::K) -> Self::K {
                std::array::from_fn(|l| !a[l])
            }
            #[inline(always)]
            fn bits(m: Self::K) -> u32 {
                (0..N).fold(0, |a, l| a | (<$e as Real>::top_bit(m[l]) << l))
            }
        }
    };
}

/// The plain loops on f64 lanes: the generic build, and any target.
#[derive(Clone, Copy)]
pub(crate) struct Plain;
plain_arch!(Plain, f64);

/// The plain loops on f32 lanes (`mixed`'s contact math on the generic build).
#[derive(Clone, Copy)]
pub(crate) struct Plain32;
plain_arch!(Plain32, f32);

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx2x32, Avx2x4, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Arch, Ln};
    use std::arch::x86_64::*;

    // SAFETY (every `unsafe` block below): these types are used only inside functions
    // built with `target_feature(enable = "avx2")` or AVX-512 (which implies it), on a
    // machine that has it (`SimdPath::supported`); every load and store is unaligned and
    // in the bounds its caller states.

    /// The 4 × 4 transposition of four rows of four f64 (its own inverse).
    #[inline(always)]
    fn transpose4(r: [__m256d; 4]) -> [__m256d; 4] {
        // SAFETY: see above.
        unsafe {
            let (t0, t1) = (_mm256_unpacklo_pd(r[0], r[1]), _mm256_unpackhi_pd(r[0], r[1]));
            let (t2, t3) = (_mm256_unpacklo_pd(r[2], r[3]), _mm256_unpackhi_pd(r[2], r[3]));
            [
                _mm256_permute2f128_pd::<0x20>(t0, t2),
                _mm256_permute2f128_pd::<0x20>(t1, t3),
                _mm256_permute2f128_pd::<0x31>(t0, t2),
                _mm256_permute2f128_pd::<0x31>(t1, t3),
            ]
        }
    }

    // No closure below holds an intrinsic: a closure does not inherit its function's
    // target features, so an intrinsic in it would not be inlined.

    /// Four rows of `W` (3 or 4) f64 as four registers of four lanes, the first `W` of
    /// them the rows' numbers (a row of three is loaded under a mask: its fourth number
    /// is neither read nor used).
    #[inline(always)]
    unsafe fn load4<const W: usize, const N: usize>(p: &[*const f64; N], h: usize) -> [__m256d; 4] {
        const { assert!(W == 3 || W == 4) };
        // SAFETY: the caller's, and see above.
        unsafe {
            let (a, b, c, d) = (p[4 * h], p[4 * h + 1], p[4 * h + 2], p[4 * h + 3]);
            if W == 4 {
                transpose4([_mm256_loadu_pd(a), _mm256_loadu_pd(b), _mm256_loadu_pd(c), _mm256_loadu_pd(d)])
            } else {
                let m = _mm256_set_epi64x(0, -1, -1, -1);
                transpose4([
                    _mm256_maskload_pd(a, m),
                    _mm256_maskload_pd(b, m),
                    _mm256_maskload_pd(c, m),
                    _mm256_maskload_pd(d, m),
                ])
            }
        }
    }

    /// The inverse of `load4` (a row of three is stored as two numbers and one; `v[3]`
    /// is then not stored).
    #[inline(always)]
    unsafe fn store4<const W: usize, const N: usize>(p: &[*mut f64; N], h: usize, v: [__m256d; 4]) {
        const { assert!(W == 3 || W == 4) };
        // SAFETY: the caller's, and see above.
        unsafe {
            let rows = transpose4(v);
            for (r, &row) in rows.iter().enumerate() {
                let q = p[4 * h + r];
                if W == 4 {
                    _mm256_storeu_pd(q, row);
                } else {
                    _mm_storeu_pd(q, _mm256_castpd256_pd128(row));
                    _mm_store_sd(q.add(2), _mm256_extractf128_pd::<1>(row));
                }
            }
        }
    }

    /// The first `W` of four registers (`W` ≤ 4; no intrinsic).
    #[inline(always)]
    fn first<T: Copy, const W: usize>(v: [T; 4]) -> [T; W] {
        std::array::from_fn(|k| v[k])
    }

    /// Four registers from `W`, the rest `fill` (no intrinsic).
    #[inline(always)]
    fn padded<T: Copy, const W: usize>(v: &[T; W], fill: T) -> [T; 4] {
        std::array::from_fn(|k| if k < W { v[k] } else { fill })
    }

    /// The `Arch` of one 256-bit register per lane set (and per mask), from its AVX
    /// intrinsics: `Avx2x4` (four f64) and `Avx2x32` (eight f32) are the same code on
    /// `pd` and `ps`. A mask is all ones or zero per lane, so blendv's sign test picks
    /// whole lanes; `not` is an xor with all ones. What follows the `;` goes into the impl
    /// (f64's rows by `load4`/`store4`; f32 lanes keep the trait's lane-by-lane rows).
    macro_rules! one_ymm_arch {
        (
            $name:ident, $n:literal, $e:ty, $reg:ty, $all_ones:expr,
            loadu $loadu:ident, storeu $storeu:ident, set1 $set1:ident, setzero $setzero:ident,
            add $add:ident, sub $sub:ident, mul $mul:ident, div $div:ident, sqrt $sqrt:ident,
            xor $xor:ident, andnot $andnot:ident, and $and:ident, or $or:ident,
            cmp $cmp:ident, blendv $blendv:ident, movemask $movemask:ident;
            $($rows:tt)*
        ) => {
            impl Arch<$n> for $name {
                type E = $e;
                type L = $reg;
                type K = $reg;
                #[inline(always)]
                fn lanes(v: Self::L) -> Ln<Self, $n> {
                    let mut o = [0.0; $n];
                    // SAFETY: see above.
                    unsafe { $storeu(o.as_mut_ptr(), v) };
                    o
                }
                #[inline(always)]
                fn of_lanes(a: Ln<Self, $n>) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $loadu(a.as_ptr()) }
                }
                #[inline(always)]
                fn splat(v: $e) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $set1(v) }
                }
                #[inline(always)]
                fn add(a: Self::L, b: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $add(a, b) }
                }
                #[inline(always)]
                fn sub(a: Self::L, b: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $sub(a, b) }
                }
                #[inline(always)]
                fn mul(a: Self::L, b: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $mul(a, b) }
                }
                #[inline(always)]
                fn div(a: Self::L, b: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $div(a, b) }
                }
                #[inline(always)]
                fn sqrt(a: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $sqrt(a) }
                }
                #[inline(always)]
                fn neg(a: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $xor(a, $set1(-0.0)) }
                }
                #[inline(always)]
                fn abs(a: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $andnot($set1(-0.0), a) }
                }
                #[inline(always)]
                fn lt(a: Self::L, b: Self::L) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $cmp::<_CMP_LT_OQ>(a, b) }
                }
                #[inline(always)]
                fn ge(a: Self::L, b: Self::L) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $cmp::<_CMP_GE_OQ>(a, b) }
                }
                #[inline(always)]
                fn eq(a: Self::L, b: Self::L) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $cmp::<_CMP_EQ_OQ>(a, b) }
                }
                #[inline(always)]
                fn select(m: Self::K, a: Self::L, b: Self::L) -> Self::L {
                    // SAFETY: see above.
                    unsafe { $blendv(b, a, m) }
                }
                #[inline(always)]
                fn none() -> Self::K {
                    // SAFETY: see above.
                    unsafe { $setzero() }
                }
                #[inline(always)]
                fn and(a: Self::K, b: Self::K) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $and(a, b) }
                }
                #[inline(always)]
                fn or(a: Self::K, b: Self::K) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $or(a, b) }
                }
                #[inline(always)]
                fn not(a: Self::K) -> Self::K {
                    // SAFETY: see above.
                    unsafe { $xor(a, $all_ones) }
                }
                #[inline(always)]
                fn bits(m: Self::K) -> u32 {
                    // SAFETY: see above.
                    unsafe { $movemask(m) as u32 }
                }
                $($rows)*
            }
        };
    }

    /// AVX2 on four f64 lanes: one 256-bit register per lane set, masks likewise. Half
    /// the registers of `Avx2` per value, so the law keeps more of its values in AVX2's
    /// sixteen registers.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2x4;
    one_ymm_arch!(
        Avx2x4, 4, f64, __m256d, _mm256_castsi256_pd(_mm256_set1_epi64x(-1)),
        loadu _mm256_loadu_pd, storeu _mm256_storeu_pd, set1 _mm256_set1_pd, setzero _mm256_setzero_pd,
        add _mm256_add_pd, sub _mm256_sub_pd, mul _mm256_mul_pd, div _mm256_div_pd, sqrt _mm256_sqrt_pd,
        xor _mm256_xor_pd, andnot _mm256_andnot_pd, and _mm256_and_pd, or _mm256_or_pd,
        cmp _mm256_cmp_pd, blendv _mm256_blendv_pd, movemask _mm256_movemask_pd;
        #[inline(always)]
        unsafe fn load_rows<const W: usize>(p: [*const f64; 4]) -> [Self::L; W] {
            // SAFETY: the caller's.
            first(unsafe { load4::<W, 4>(&p, 0) })
        }
        #[inline(always)]
        unsafe fn store_rows<const W: usize>(p: [*mut f64; 4], v: [Self::L; W]) {
            // SAFETY: the caller's, and see above.
            unsafe { store4::<W, 4>(&p, 0, padded(&v, _mm256_setzero_pd())) }
        }
    );

    /// AVX2 on f32 lanes: eight f32 in one 256-bit register (`mixed`'s contact math).
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2x32;
    one_ymm_arch!(
        Avx2x32, 8, f32, __m256, _mm256_castsi256_ps(_mm256_set1_epi32(-1)),
        loadu _mm256_loadu_ps, storeu _mm256_storeu_ps, set1 _mm256_set1_ps, setzero _mm256_setzero_ps,
        add _mm256_add_ps, sub _mm256_sub_ps, mul _mm256_mul_ps, div _mm256_div_ps, sqrt _mm256_sqrt_ps,
        xor _mm256_xor_ps, andnot _mm256_andnot_ps, and _mm256_and_ps, or _mm256_or_ps,
        cmp _mm256_cmp_ps, blendv _mm256_blendv_ps, movemask _mm256_movemask_ps;
    );

    /// AVX2: `8` f64 in two 256-bit registers, masks likewise.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2;

    /// `$e` on each of the two registers of the named lane sets, written out twice (no
    /// closure: see above).
    macro_rules! pair {
        (|$a:ident $(, $b:ident)*| $e:expr) => {
            // SAFETY: see above.
            unsafe {
                [
                    { let $a = $a[0]; $(let $b = $b[0];)* $e },
                    { let $a = $a[1]; $(let $b = $b[1];)* $e },
                ]
            }
        };
    }
    impl Arch<8> for Avx2 {
        type E = f64;
        type L = [__m256d; 2];
        type K = [__m256d; 2];
        #[inline(always)]
        fn lanes(v: Self::L) -> Ln<Self, 8> {
            let mut o = [0.0; 8];
            // SAFETY: see above.
            unsafe {
                _mm256_storeu_pd(o.as_mut_ptr(), v[0]);
                _mm256_storeu_pd(o.as_mut_ptr().add(4), v[1]);
            }
            o
        }
        #[inline(always)]
        fn of_lanes(a: Ln<Self, 8>) -> Self::L {
            // SAFETY: see above.
            unsafe { [_mm256_loadu_pd(a.as_ptr()), _mm256_loadu_pd(a.as_ptr().add(4))] }
        }
        #[inline(always)]
        fn splat(v: f64) -> Self::L {
            // SAFETY: see above.
            unsafe { [_mm256_set1_pd(v); 2] }
        }
        #[inline(always)]
        fn add(a: Self::L, b: Self::L) -> Self::L {
            pair!(|a, b| _mm256_add_pd(a, b))
        }
        #[inline(always)]
        fn sub(a: Self::L, b: Self::L) -> Self::L {
            pair!(|a, b| _mm256_sub_pd(a, b))
        }
        #[inline(always)]
        fn mul(a: Self::L, b: Self::L) -> Self::L {
            pair!(|a, b| _mm256_mul_pd(a, b))
        }
        #[inline(always)]
        fn div(a: Self::L, b: Self::L) -> Self::L {
            pair!(|a, b| _mm256_div_pd(a, b))
        }
        #[inline(always)]
        fn sqrt(a: Self::L) -> Self::L {
            pair!(|a| _mm256_sqrt_pd(a))
        }
        #[inline(always)]
        fn neg(a: Self::L) -> Self::L {
            pair!(|a| _mm256_xor_pd(a, _mm256_set1_pd(-0.0)))
        }
        #[inline(always)]
        fn abs(a: Self::L) -> Self::L {
            pair!(|a| _mm256_andnot_pd(_mm256_set1_pd(-0.0), a))
        }
        #[inline(always)]
        fn lt(a: Self::L, b: Self::L) -> Self::K {
            pair!(|a, b| _mm256_cmp_pd::<_CMP_LT_OQ>(a, b))
        }
        #[inline(always)]
        fn ge(a: Self::L, b: Self::L) -> Self::K {
            pair!(|a, b| _mm256_cmp_pd::<_CMP_GE_OQ>(a, b))
        }
        #[inline(always)]
        fn eq(a: Self::L, b: Self::L) -> Self::K {
            pair!(|a, b| _mm256_cmp_pd::<_CMP_EQ_OQ>(a, b))
        }
        /// The mask lanes are all ones or zero, so blendv's sign test picks whole lanes.
        #[inline(always)]
        fn select(m: Self::K, a: Self::L, b: Self::L) -> Self::L {
            pair!(|m, a, b| _mm256_blendv_pd(b, a, m))
        }
        #[inline(always)]
        fn none() -> Self::K {
            // SAFETY: see above.
            unsafe { [_mm256_setzero_pd(); 2] }
        }
        #[inline(always)]
        fn and(a: Self::K, b: Self::K) -> Self::K {
            pair!(|a, b| _mm256_and_pd(a, b))
        }
        #[inline(always)]
        fn or(a: Self::K, b: Self::K) -> Self::K {
            pair!(|a, b| _mm256_or_pd(a, b))
        }
        #[inline(always)]
        fn not(a: Self::K) -> Self::K {
            pair!(|a| _mm256_xor_pd(a, _mm256_castsi256_pd(_mm256_set1_epi64x(-1))))
        }
        #[inline(always)]
        fn bits(m: Self::K) -> u32 {
            // SAFETY: see above.
            unsafe { (_mm256_movemask_pd(m[0]) | (_mm256_movemask_pd(m[1]) << 4)) as u32 }
        }
        #[inline(always)]
        unsafe fn load_rows<const W: usize>(p: [*const f64; 8]) -> [Self::L; W] {
            // SAFETY: the caller's.
            let (lo, hi) = unsafe { (load4::<W, _>(&p, 0), load4::<W, _>(&p, 1)) };
            first([[lo[0], hi[0]], [lo[1], hi[1]], [lo[2], hi[2]], [lo[3], hi[3]]])
        }
        #[inline(always)]
        unsafe fn store_rows<const W: usize>(p: [*mut f64; 8], v: [Self::L; W]) {
            // SAFETY: the caller's, and see above.
            unsafe {
                let v = padded(&v, [_mm256_setzero_pd(); 2]);
                store4::<W, _>(&p, 0, [v[0][0], v[1][0], v[2][0], v[3][0]]);
                store4::<W, _>(&p, 1, [v[0][1], v[1][1], v[2][1], v[3][1]]);
            }
        }
    }

    /// AVX-512 (F, DQ): `8` f64 in one 512-bit register, masks in a mask register.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx512;

    impl Arch<8> for Avx512 {
        type E = f64;
        type L = __m512d;
        type K = __mmask8;
        #[inline(always)]
        fn lanes(v: Self::L) -> Ln<Self, 8> {
            let mut o = [0.0; 8];
            // SAFETY: see above.
            unsafe { _mm512_storeu_pd(o.as_mut_ptr(), v) };
            o
        }
        #[inline(always)]
        fn of_lanes(a: Ln<Self, 8>) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_loadu_pd(a.as_ptr()) }
        }
        #[inline(always)]
        fn splat(v: f64) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_set1_pd(v) }
        }
        #[inline(always)]
        fn add(a: Self::L, b: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_add_pd(a, b) }
        }
        #[inline(always)]
        fn sub(a: Self::L, b: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_sub_pd(a, b) }
        }
        #[inline(always)]
        fn mul(a: Self::L, b: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_mul_pd(a, b) }
        }
        #[inline(always)]
        fn div(a: Self::L, b: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_div_pd(a, b) }
        }
        #[inline(always)]
        fn sqrt(a: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_sqrt_pd(a) }
        }
        #[inline(always)]
        fn neg(a: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_xor_pd(a, _mm512_set1_pd(-0.0)) }
        }
        #[inline(always)]
        fn abs(a: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_andnot_pd(_mm512_set1_pd(-0.0), a) }
        }
        #[inline(always)]
        fn lt(a: Self::L, b: Self::L) -> Self::K {
            // SAFETY: see above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, b) }
        }
        #[inline(always)]
        fn ge(a: Self::L, b: Self::L) -> Self::K {
            // SAFETY: see above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_GE_OQ>(a, b) }
        }
        #[inline(always)]
        fn eq(a: Self::L, b: Self::L) -> Self::K {
            // SAFETY: see above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(a, b) }
        }
        #[inline(always)]
        fn select(m: Self::K, a: Self::L, b: Self::L) -> Self::L {
            // SAFETY: see above.
            unsafe { _mm512_mask_blend_pd(m, b, a) }
        }
        #[inline(always)]
        fn none() -> Self::K {
            0
        }
        #[inline(always)]
        fn and(a: Self::K, b: Self::K) -> Self::K {
            a & b
        }
        #[inline(always)]
        fn or(a: Self::K, b: Self::K) -> Self::K {
            a | b
        }
        #[inline(always)]
        fn not(a: Self::K) -> Self::K {
            !a
        }
        #[inline(always)]
        fn bits(m: Self::K) -> u32 {
            m as u32
        }
        #[inline(always)]
        unsafe fn load_rows<const W: usize>(p: [*const f64; 8]) -> [Self::L; W] {
            // SAFETY: the caller's, and see above.
            unsafe {
                let (lo, hi) = (load4::<W, _>(&p, 0), load4::<W, _>(&p, 1));
                let mut o = [_mm512_setzero_pd(); 4];
                for k in 0..4 {
                    o[k] = _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(lo[k]), hi[k]);
                }
                first(o)
            }
        }
        #[inline(always)]
        unsafe fn store_rows<const W: usize>(p: [*mut f64; 8], v: [Self::L; W]) {
            // SAFETY: the caller's, and see above.
            unsafe {
                let v = padded(&v, _mm512_setzero_pd());
                let (mut lo, mut hi) = ([_mm256_setzero_pd(); 4], [_mm256_setzero_pd(); 4]);
                for k in 0..4 {
                    lo[k] = _mm512_castpd512_pd256(v[k]);
                    hi[k] = _mm512_extractf64x4_pd::<1>(v[k]);
                }
                store4::<W, _>(&p, 0, lo);
                store4::<W, _>(&p, 1, hi);
            }
        }
    }
}

/// Contacts per batch where a path does not say otherwise: one AVX-512 register of f64,
/// two of AVX2 (`Avx2x4` takes four, one register), four of SSE2.
pub(crate) const LANES: usize = 8;

/// `N` numbers of `A` (f64 or f32).
#[derive(Clone, Copy)]
pub(crate) struct F<A: Arch<N>, const N: usize>(pub(crate) A::L, PhantomData<A>);
/// A lane mask.
#[derive(Clone, Copy)]
pub(crate) struct M<A: Arch<N>, const N: usize>(A::K);

impl<A: Arch<N>, const N: usize> F<A, N> {
    #[inline(always)]
    fn new(v: A::L) -> F<A, N> {
        F(v, PhantomData)
    }
    #[inline(always)]
    pub(crate) fn splat(v: f64) -> F<A, N> {
        F::new(A::splat(A::E::of(v)))
    }
    /// Lanes from f64 values (rounded to nearest where `A`'s lanes are f32).
    #[inline(always)]
    pub(crate) fn of(v: [f64; N]) -> F<A, N> {
        F::new(A::of_lanes(std::array::from_fn(|l| A::E::of(v[l]))))
    }
    /// Every lane as f64 (exact).
    #[inline(always)]
    pub(crate) fn to_f64(self) -> [f64; N] {
        A::lanes(self.0).map(Into::into)
    }
    /// Lane `l` as f64 (exact).
    #[inline(always)]
    pub(crate) fn at(&self, l: usize) -> f64 {
        A::lanes(self.0)[l].into()
    }
    #[inline(always)]
    fn sqrt(self) -> F<A, N> {
        F::new(A::sqrt(self.0))
    }
    #[inline(always)]
    fn abs(self) -> F<A, N> {
        F::new(A::abs(self.0))
    }
    #[inline(always)]
    fn lt(self, o: F<A, N>) -> M<A, N> {
        M(A::lt(self.0, o.0))
    }
    #[inline(always)]
    fn gt(self, o: F<A, N>) -> M<A, N> {
        o.lt(self)
    }
    #[inline(always)]
    fn ge(self, o: F<A, N>) -> M<A, N> {
        M(A::ge(self.0, o.0))
    }
    #[inline(always)]
    fn eq(self, o: F<A, N>) -> M<A, N> {
        M(A::eq(self.0, o.0))
    }
}

impl<A: Arch<N>, const N: usize> M<A, N> {
    #[inline(always)]
    fn none() -> M<A, N> {
        M(A::none())
    }
    #[inline(always)]
    fn and(self, o: M<A, N>) -> M<A, N> {
        M(A::and(self.0, o.0))
    }
    #[inline(always)]
    fn or(self, o: M<A, N>) -> M<A, N> {
        M(A::or(self.0, o.0))
    }
    #[inline(always)]
    fn not(self) -> M<A, N> {
        M(A::not(self.0))
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.bits() != 0
    }
    /// Bit l set where lane l is.
    #[inline(always)]
    fn bits(self) -> u32 {
        A::bits(self.0)
    }
    /// `a` where the mask is set, `b` elsewhere (bit for bit).
    #[inline(always)]
    fn select(self, a: F<A, N>, b: F<A, N>) -> F<A, N> {
        F::new(A::select(self.0, a.0, b.0))
    }
    #[inline(always)]
    fn select_v(self, a: V<A, N>, b: V<A, N>) -> V<A, N> {
        V { x: self.select(a.x, b.x), y: self.select(a.y, b.y), z: self.select(a.z, b.z) }
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident) => {
        impl<A: Arch<N>, const N: usize> $tr for F<A, N> {
            type Output = F<A, N>;
            #[inline(always)]
            fn $f(self, o: F<A, N>) -> F<A, N> {
                F::new(A::$f(self.0, o.0))
            }
        }
    };
}
binop!(Add, add);
binop!(Sub, sub);
binop!(Mul, mul);
binop!(Div, div);

impl<A: Arch<N>, const N: usize> Neg for F<A, N> {
    type Output = F<A, N>;
    #[inline(always)]
    fn neg(self) -> F<A, N> {
        F::new(A::neg(self.0))
    }
}

/// `N` vectors, as [`V3`] does them.
#[derive(Clone, Copy)]
pub(crate) struct V<A: Arch<N>, const N: usize> {
    pub(crate) x: F<A, N>,
    pub(crate) y: F<A, N>,
    pub(crate) z: F<A, N>,
}

impl<A: Arch<N>, const N: usize> V<A, N> {
    #[inline(always)]
    fn zero() -> V<A, N> {
        V { x: F::splat(0.0), y: F::splat(0.0), z: F::splat(0.0) }
    }
    #[inline(always)]
    pub(crate) fn gather(f: impl Fn(usize) -> V3) -> V<A, N> {
        let v: [V3; N] = std::array::from_fn(f);
        V { x: F::of(v.map(|v| v.x)), y: F::of(v.map(|v| v.y)), z: F::of(v.map(|v| v.z)) }
    }
    /// The vectors `s[idx[l]]` in lanes, by [`Arch::load_rows`] (the values `gather` gives).
    #[inline(always)]
    pub(crate) fn load(s: &[V3], idx: &[usize; N]) -> V<A, N> {
        // SAFETY: the rows are in bounds (`rows`), and a `V3` is three f64 (`repr(C)`).
        let [x, y, z] = unsafe { A::load_rows::<3>(rows(s, idx, 0)) };
        V { x: F(x, PhantomData), y: F(y, PhantomData), z: F(z, PhantomData) }
    }
    /// Write lane l to `s[idx[l]]` (distinct indices), by [`Arch::store_rows`].
    #[inline(always)]
    pub(crate) fn store(&self, s: &mut [V3], idx: &[usize; N]) {
        // SAFETY: the rows are in bounds and distinct (`rows_mut`), three f64 each.
        unsafe { A::store_rows::<3>(rows_mut(s, idx, 0), [self.x.0, self.y.0, self.z.0]) }
    }
    #[inline(always)]
    pub(crate) fn lane(&self, l: usize) -> V3 {
        V3::new(self.x.at(l), self.y.at(l), self.z.at(l))
    }
    #[inline(always)]
    fn dot(self, o: V<A, N>) -> F<A, N> {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn cross(self, o: V<A, N>) -> V<A, N> {
        V { x: self.y * o.z - self.z * o.y, y: self.z * o.x - self.x * o.z, z: self.x * o.y - self.y * o.x }
    }
    #[inline(always)]
    pub(crate) fn norm2(self) -> F<A, N> {
        self.dot(self)
    }
    #[inline(always)]
    fn norm(self) -> F<A, N> {
        self.norm2().sqrt()
    }
    #[inline(always)]
    fn normalized(self) -> V<A, N> {
        self / self.norm()
    }
}

impl<A: Arch<N>, const N: usize> Add for V<A, N> {
    type Output = V<A, N>;
    #[inline(always)]
    fn add(self, o: V<A, N>) -> V<A, N> {
        V { x: self.x + o.x, y: self.y + o.y, z: self.z + o.z }
    }
}
impl<A: Arch<N>, const N: usize> Sub for V<A, N> {
    type Output = V<A, N>;
    #[inline(always)]
    fn sub(self, o: V<A, N>) -> V<A, N> {
        V { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
}
impl<A: Arch<N>, const N: usize> Neg for V<A, N> {
    type Output = V<A, N>;
    #[inline(always)]
    fn neg(self) -> V<A, N> {
        V { x: -self.x, y: -self.y, z: -self.z }
    }
}
impl<A: Arch<N>, const N: usize> Mul<F<A, N>> for V<A, N> {
    type Output = V<A, N>;
    #[inline(always)]
    fn mul(self, s: F<A, N>) -> V<A, N> {
        V { x: self.x * s, y: self.y * s, z: self.z * s }
    }
}
impl<A: Arch<N>, const N: usize> Div<F<A, N>> for V<A, N> {
    type Output = V<A, N>;
    #[inline(always)]
    fn div(self, s: F<A, N>) -> V<A, N> {
        V { x: self.x / s, y: self.y / s, z: self.z / s }
    }
}

/// `N` quaternions, rotating as [`Quat`] does.
#[derive(Clone, Copy)]
pub(crate) struct Q<A: Arch<N>, const N: usize> {
    w: F<A, N>,
    u: V<A, N>,
}

impl<A: Arch<N>, const N: usize> Q<A, N> {
    /// The quaternions `s[idx[l]]` in lanes, by [`Arch::load_rows`] (the values `gather` gives).
    #[inline(always)]
    pub(crate) fn load(s: &[Quat], idx: &[usize; N]) -> Q<A, N> {
        // SAFETY: the rows are in bounds (`rows`), and a `Quat` is four f64, w x y z (`repr(C)`).
        let [w, x, y, z] = unsafe { A::load_rows::<4>(rows(s, idx, 0)) };
        Q { w: F(w, PhantomData), u: V { x: F(x, PhantomData), y: F(y, PhantomData), z: F(z, PhantomData) } }
    }
    #[inline(always)]
    fn rotate(self, v: V<A, N>) -> V<A, N> {
        let t = self.u.cross(v) * F::splat(2.0);
        v + t * self.w + self.u.cross(t)
    }
    #[inline(always)]
    fn rotate_inverse(self, v: V<A, N>) -> V<A, N> {
        Q { w: self.w, u: -self.u }.rotate(v)
    }
    /// Write lane l to `s[idx[l]]` (distinct indices), by [`Arch::store_rows`].
    #[inline(always)]
    pub(crate) fn store(&self, s: &mut [Quat], idx: &[usize; N]) {
        // SAFETY: the rows are in bounds and distinct (`rows_mut`), four f64 each, w x y z.
        unsafe { A::store_rows::<4>(rows_mut(s, idx, 0), [self.w.0, self.u.x.0, self.u.y.0, self.u.z.0]) }
    }
    /// [`Quat::from_rotation_vector`], lane by lane: the series where the angle is
    /// below 1e-5, libm's cos and sin (one lane at a time) where it is not.
    #[inline(always)]
    pub(crate) fn from_rotation_vector(theta: V<A, N>) -> Q<A, N> {
        let angle = theta.norm();
        let half = F::splat(0.5) * angle;
        let h2 = half * half;
        let one = F::splat(1.0);
        let mut c = one - h2 * F::splat(0.5) + h2 * h2 / F::splat(24.0);
        let mut s_over_angle = F::splat(0.5) * (one - h2 / F::splat(6.0) + h2 * h2 / F::splat(120.0));
        let large = angle.lt(F::splat(1e-5)).not();
        if large.any() {
            let (bits, half, angle) = (large.bits(), half.to_f64(), angle.to_f64());
            let (mut cl, mut sl) = (A::lanes(c.0), A::lanes(s_over_angle.0));
            for l in (0..N).filter(|l| bits & (1 << l) != 0) {
                cl[l] = A::E::of(libm::cos(half[l]));
                sl[l] = A::E::of(libm::sin(half[l]) / angle[l]);
            }
            (c, s_over_angle) = (F::new(A::of_lanes(cl)), F::new(A::of_lanes(sl)));
        }
        Q { w: c, u: theta * s_over_angle }
    }
    /// [`Quat::then_after`]: the rotation `o` followed by `self`.
    #[inline(always)]
    pub(crate) fn then_after(self, o: Q<A, N>) -> Q<A, N> {
        let (s, u) = (self, self.u);
        Q {
            w: s.w * o.w - u.x * o.u.x - u.y * o.u.y - u.z * o.u.z,
            u: V {
                x: s.w * o.u.x + u.x * o.w + u.y * o.u.z - u.z * o.u.y,
                y: s.w * o.u.y - u.x * o.u.z + u.y * o.w + u.z * o.u.x,
                z: s.w * o.u.z + u.x * o.u.y - u.y * o.u.x + u.z * o.w,
            },
        }
    }
    /// [`Quat::normalized`].
    #[inline(always)]
    pub(crate) fn normalized(self) -> Q<A, N> {
        let n = (self.w * self.w + self.u.x * self.u.x + self.u.y * self.u.y + self.u.z * self.u.z).sqrt();
        Q { w: self.w / n, u: V { x: self.u.x / n, y: self.u.y / n, z: self.u.z / n } }
    }
}

/// The state of `N` contacts ([`Contact`] without the monomer ids).
#[derive(Clone, Copy)]
pub(crate) struct ContactLanes<A: Arch<N>, const N: usize> {
    pub(crate) n1: V<A, N>,
    pub(crate) n2: V<A, N>,
    pub(crate) twist: F<A, N>,
    pub(crate) delta_prev: F<A, N>,
    pub(crate) normal_prev: V<A, N>,
    pub(crate) y_prev: F<A, N>,
}

impl<A: Arch<N>, const N: usize> ContactLanes<A, N> {
    /// The state of contacts `c[l]`, by [`Arch::load_rows`] on the store's rows (the
    /// values `gather` gives): three runs of four numbers from the contact's second word.
    #[inline(always)]
    pub(crate) fn load(cs: &[Contact], idx: &[usize; N]) -> ContactLanes<A, N> {
        // SAFETY: the rows are in bounds (`rows`); words 1..13 of a `Contact` are its
        // twelve f64 (`_CONTACT_WORDS`).
        let ([n1x, n1y, n1z, n2x], [n2y, n2z, twist, delta_prev], [nx, ny, nz, y_prev]) = unsafe {
            (
                A::load_rows::<4>(rows(cs, idx, 1)),
                A::load_rows::<4>(rows(cs, idx, 5)),
                A::load_rows::<4>(rows(cs, idx, 9)),
            )
        };
        let f = |a| F(a, PhantomData);
        ContactLanes {
            n1: V { x: f(n1x), y: f(n1y), z: f(n1z) },
            n2: V { x: f(n2x), y: f(n2y), z: f(n2z) },
            twist: f(twist),
            delta_prev: f(delta_prev),
            normal_prev: V { x: f(nx), y: f(ny), z: f(nz) },
            y_prev: f(y_prev),
        }
    }
    /// Write every lane back into its contact `cs[idx[l]]` (all of its state: the
    /// pointers a limit did not move are the bits loaded), by [`Arch::store_rows`]. The
    /// indices are distinct.
    #[inline(always)]
    pub(crate) fn store(&self, cs: &mut [Contact], idx: &[usize; N]) {
        let (n1, n2, np) = (self.n1, self.n2, self.normal_prev);
        // SAFETY: the rows are in bounds and distinct (`rows_mut`); the words as in `load`.
        unsafe {
            A::store_rows::<4>(rows_mut(cs, idx, 1), [n1.x.0, n1.y.0, n1.z.0, n2.x.0]);
            A::store_rows::<4>(rows_mut(cs, idx, 5), [n2.y.0, n2.z.0, self.twist.0, self.delta_prev.0]);
            A::store_rows::<4>(rows_mut(cs, idx, 9), [np.x.0, np.y.0, np.z.0, self.y_prev.0]);
        }
    }
    /// Write lane `l` back into its contact; the pointers only where an inelastic
    /// limit moved them (`PairLanes::corrected`), the rest of the time they are as loaded.
    #[inline(always)]
    pub(crate) fn scatter(&self, l: usize, pointers_moved: bool, c: &mut Contact) {
        if pointers_moved {
            c.n1 = self.n1.lane(l);
            c.n2 = self.n2.lane(l);
        }
        c.twist = self.twist.at(l);
        c.delta_prev = self.delta_prev.at(l);
        c.normal_prev = self.normal_prev.lane(l);
        c.y_prev = self.y_prev.at(l);
    }
}

/// What `N` contacts put out: forces, torques, whether each broke, and each lane's
/// losses (added to the books by the caller, lane by lane, where `slid`, `rolled`,
/// `twisted` have the lane's bit).
pub(crate) struct PairLanes<A: Arch<N>, const N: usize> {
    /// Bit l set: lane l broke.
    pub(crate) broke: u32,
    pub(crate) force_i: V<A, N>,
    pub(crate) torque_i: V<A, N>,
    pub(crate) torque_j: V<A, N>,
    pub(crate) damping: F<A, N>,
    pub(crate) sliding: F<A, N>,
    /// Bit l set: lane l slid (its `sliding` loss is booked); likewise below.
    pub(crate) slid: u32,
    pub(crate) rolling: F<A, N>,
    pub(crate) rolled: u32,
    pub(crate) twisting: F<A, N>,
    pub(crate) twisted: u32,
    /// Bit l set: lane l's pointers were moved onto a limit (stored n1, n2 change).
    pub(crate) corrected: u32,
}

impl<A: Arch<N>, const N: usize> PairLanes<A, N> {
    /// Store every lane's forces and torques in `outs[idx[l]]`, by [`Arch::store_rows`]
    /// (two runs of four numbers, then the ninth). The indices are distinct.
    #[inline(always)]
    pub(crate) fn store_outputs(&self, outs: &mut [ContactOut], idx: &[usize; N]) {
        let (f, ti, tj) = (self.force_i, self.torque_i, self.torque_j);
        // SAFETY: the rows are in bounds and distinct (`rows_mut`); a `ContactOut` is nine
        // f64 (`repr(C)`).
        unsafe {
            A::store_rows::<4>(rows_mut(outs, idx, 0), [f.x.0, f.y.0, f.z.0, ti.x.0]);
            A::store_rows::<4>(rows_mut(outs, idx, 4), [ti.y.0, ti.z.0, tj.x.0, tj.y.0]);
        }
        let z = tj.z.to_f64();
        for l in 0..N {
            outs[idx[l]].torque_j.z = z[l];
        }
    }
}

/// Pointers to word `word` of rows `s[idx[l]]` (plain loops: the law is large enough
/// that the compiler does not inline an array's `map` into it). Panics on an index out of
/// bounds, so each pointer is valid for the row's words.
#[inline(always)]
fn rows<T, const N: usize>(s: &[T], idx: &[usize; N], word: usize) -> [*const f64; N] {
    let mut p = [std::ptr::null(); N];
    for l in 0..N {
        p[l] = (&s[idx[l]] as *const T as *const f64).wrapping_add(word);
    }
    p
}

/// [`rows`] for writing: the rows must be distinct (checked in debug builds).
#[inline(always)]
fn rows_mut<T, const N: usize>(s: &mut [T], idx: &[usize; N], word: usize) -> [*mut f64; N] {
    debug_assert!((1..N).all(|l| !idx[..l].contains(&idx[l])), "rows written twice");
    let base = s.as_mut_ptr();
    let mut p = [std::ptr::null_mut(); N];
    for l in 0..N {
        assert!(idx[l] < s.len(), "row out of bounds");
        p[l] = (base.wrapping_add(idx[l]) as *mut f64).wrapping_add(word);
    }
    p
}

/// `Contact`'s words as `ContactLanes::load` reads them: the ids in the first, then
/// n1, n2, twist, delta_prev, normal_prev, y_prev; `ContactOut` is nine f64.
const _CONTACT_WORDS: () = {
    use std::mem::{offset_of, size_of};
    assert!(offset_of!(Contact, n1) == 8 && offset_of!(Contact, n2) == 32);
    assert!(offset_of!(Contact, twist) == 56 && offset_of!(Contact, delta_prev) == 64);
    assert!(offset_of!(Contact, normal_prev) == 72 && offset_of!(Contact, y_prev) == 96);
    assert!(size_of::<Contact>() == 104 && size_of::<ContactOut>() == 72);
    assert!(size_of::<V3>() == 24 && size_of::<Quat>() == 32 && offset_of!(Quat, w) == 0);
};

/// h(t) and h'(t) of [`crate::jkr`], lane by lane.
#[inline(always)]
fn jkr_h<A: Arch<N>, const N: usize>(t: F<A, N>) -> (F<A, N>, F<A, N>) {
    let a = F::splat(Y_BREAK);
    let p = F::splat(18.0) * a * a + F::splat(12.0) * a * t + F::splat(3.0) * t * t;
    let sp = p.sqrt();
    (t * sp, (F::splat(2.0) * p + t * (F::splat(12.0) * a + F::splat(6.0) * t)) / (F::splat(2.0) * sp))
}

/// [`crate::jkr::jkr_sqrt_radius_ratio_near`], lane by lane: the same iterates, a lane
/// leaving the Newton loop where the scalar solve leaves it.
#[inline(always)]
fn jkr_sqrt_radius_ratio_near<A: Arch<N>, const N: usize>(delta_over_delta0: F<A, N>, y_guess: F<A, N>) -> F<A, N> {
    let zero = F::splat(0.0);
    let s = delta_over_delta0 - F::splat(DELTA_RATIO_BREAK);
    let s = s.gt(zero).select(s, zero);
    let rs = s.sqrt();
    let a = F::splat(Y_BREAK);
    let tw = y_guess - a;
    let guessed = tw.ge(zero);
    let (h, dh) = jkr_h(tw);
    let step = (h - rs) / dh;
    let next = tw - step;
    let next = next.gt(zero).select(next, zero);
    let converged = guessed.and(step.abs().lt(F::splat(1e-9)));
    let from_above = guessed.and(step.gt(zero));
    let above = guessed.select(from_above.select(tw, next), F::splat(f64::INFINITY));
    let t_small = rs * F::splat(1.0 / (18f64.sqrt() * Y_BREAK));
    let t_large = (rs * F::splat(1.0 / 3f64.sqrt())).sqrt();
    let mut t = t_small.lt(t_large).select(t_small, t_large);
    let take = above.lt(t);
    t = take.select(above, t);
    // Lanes that start from the guess's known step have one iteration fewer.
    let skip = take.and(from_above);
    t = skip.select(next, t);
    let mut active = converged.not();
    for iteration in 0..NEWTON_MAX_STEPS {
        if iteration == NEWTON_MAX_STEPS - 1 {
            active = active.and(skip.not());
        }
        if !active.any() {
            break;
        }
        let (h, dh) = jkr_h(t);
        let step = (h - rs) / dh;
        let next = t - step;
        t = active.select(next.gt(zero).select(next, zero), t);
        active = active.and(step.lt(F::splat(1e-9)).not());
    }
    converged.select(a + next, a + t)
}

/// [`crate::laws::alpha`], lane by lane.
#[inline(always)]
fn alpha<A: Arch<N>, const N: usize>(n: V<A, N>, d: V<A, N>) -> F<A, N> {
    let d2 = d.norm2();
    let nd = n.dot(d);
    d2.eq(F::splat(0.0)).select(F::splat(1.0), F::splat(1.0) / (F::splat(1.0) - nd * nd / d2))
}

/// [`super::pair_contact`] with `Pass::Step` on `N` contacts. `c` is updated in
/// every lane; lanes that broke (`broke`) must be discarded and given to the scalar law.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact_step<A: Arch<N>, const N: usize>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    xi: V<A, N>,
    xj: V<A, N>,
    qi: Q<A, N>,
    qj: Q<A, N>,
    delta_omega: V<A, N>,
    delta_torque_old: V<A, N>,
    c: &mut ContactLanes<A, N>,
) -> PairLanes<A, N> {
    let (dvec, d, delta) = separation(k, xi, xj);
    pair_contact_at(k, model, dt, inertia, dvec, d, delta, qi, qj, delta_omega, delta_torque_old, c)
}

/// The line of centres x_i − x_j, its length d and the overlap δ = 2r − d, lane by lane.
#[inline(always)]
pub(crate) fn separation<A: Arch<N>, const N: usize>(
    k: &ContactConstants,
    xi: V<A, N>,
    xj: V<A, N>,
) -> (V<A, N>, F<A, N>, F<A, N>) {
    let dvec = xi - xj;
    let d = dvec.norm();
    (dvec, d, F::splat(2.0 * k.radius) - d)
}

/// The `mixed` precision's step pass on `N` contacts (docs/gpu.md's definition, as
/// the GPU's mixed mode): the separation and the overlap in f64 (`A`), what follows in
/// f32 (`B`); the stored state and the outputs are rounded to f32 and read back as f64.
/// `broke` is decided in f64, so that the f64 scalar law the caller hands a breaking
/// contact to agrees with it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact_step_mixed<A: Arch<N, E = f64>, B: Arch<N, E = f32>, const N: usize>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    xi: V<A, N>,
    xj: V<A, N>,
    qi: Q<B, N>,
    qj: Q<B, N>,
    delta_omega: V<B, N>,
    delta_torque_old: V<B, N>,
    c: &mut ContactLanes<B, N>,
) -> PairLanes<B, N> {
    let (dvec, d, delta) = separation(k, xi, xj);
    let broke = delta.lt(F::splat(-k.delta_c)).bits();
    let v = |x: V<A, N>| V { x: F::of(x.x.to_f64()), y: F::of(x.y.to_f64()), z: F::of(x.z.to_f64()) };
    let mut out = pair_contact_at(
        k,
        model,
        dt,
        inertia,
        v(dvec),
        F::of(d.to_f64()),
        F::of(delta.to_f64()),
        qi,
        qj,
        delta_omega,
        delta_torque_old,
        c,
    );
    out.broke = broke;
    out
}

/// [`pair_contact_step`] from the separation of the two centres (`dvec`, `d`, `delta`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pair_contact_at<A: Arch<N>, const N: usize>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    dvec: V<A, N>,
    d: F<A, N>,
    delta: F<A, N>,
    qi: Q<A, N>,
    qj: Q<A, N>,
    delta_omega: V<A, N>,
    delta_torque_old: V<A, N>,
    c: &mut ContactLanes<A, N>,
) -> PairLanes<A, N> {
    let zero = F::splat(0.0);
    let inv_d = F::splat(1.0) / d;
    let n_c = dvec * inv_d;
    let tangential = model.tangential();
    let (mut n1, mut n2) = if tangential { (qi.rotate(c.n1), qj.rotate(c.n2)) } else { (V::zero(), V::zero()) };
    let broke = delta.lt(F::splat(-k.delta_c));
    // Normal: JKR (§3) plus damping (§4).
    let y = jkr_sqrt_radius_ratio_near(delta * F::splat(1.0 / k.delta0), c.y_prev);
    c.y_prev = y;
    let y3 = y * y * y;
    let mut f_normal = F::splat(4.0) * (y3 * y3 - y3) * F::splat(k.f_c);
    let ddelta = (delta - c.delta_prev) / F::splat(dt);
    let coeff = match model.normal_damping {
        Damping::None => zero,
        Damping::Viscoelastic => F::splat(k.viscoelastic_c) * y * y * F::splat(k.a0),
        Damping::Constant { c_kg_s } => F::splat(c_kg_s),
    };
    f_normal = f_normal + coeff * ddelta;
    let mut out = PairLanes {
        broke: broke.bits(),
        force_i: n_c * f_normal,
        torque_i: V::zero(),
        torque_j: V::zero(),
        damping: coeff * ddelta * ddelta * F::splat(dt),
        sliding: zero,
        slid: 0,
        rolling: zero,
        rolled: 0,
        twisting: zero,
        twisted: 0,
        corrected: 0,
    };
    c.delta_prev = delta;
    if !tangential {
        return out;
    }
    let mut dn = n1 - n2;
    let mut dn_n = dn.dot(n_c);
    let mut dn_perp = dn - n_c * dn_n;
    let mut corrected = M::none();
    if model.sliding == Law::Inelastic {
        let crit = F::splat(k.crit_slide);
        let zeta = dn_perp * F::splat(k.radius);
        let z2 = zeta.norm2();
        let over = z2.gt(crit * crit);
        if over.any() {
            let z = z2.sqrt();
            let shift = zeta * (F::splat(1.0) - crit / z);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            let two_r = F::splat(2.0 * k.radius);
            n1 = over.select_v((n1 - shift * (a1 / two_r)).normalized(), n1);
            n2 = over.select_v((n2 + shift * (a2 / two_r)).normalized(), n2);
            out.sliding = F::splat(k.k_slide) * crit * (z - crit);
            out.slid = over.bits();
            corrected = over;
        }
    }
    if model.rolling == Law::Inelastic {
        let crit = F::splat(k.crit_roll);
        let xi_r = (n1 + n2) * F::splat(k.reduced_radius);
        let r2 = xi_r.norm2();
        let over = r2.gt(crit * crit);
        if over.any() {
            let r = r2.sqrt();
            let shift = xi_r * (F::splat(1.0) - crit / r);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            let radius = F::splat(k.radius);
            n1 = over.select_v((n1 - shift * (a1 / radius)).normalized(), n1);
            n2 = over.select_v((n2 - shift * (a2 / radius)).normalized(), n2);
            out.rolling = F::splat(k.k_roll) * crit * (r - crit);
            out.rolled = over.bits();
            corrected = corrected.or(over);
        }
    }
    out.corrected = corrected.bits();
    if corrected.any() {
        c.n1 = corrected.select_v(qi.rotate_inverse(n1), c.n1);
        c.n2 = corrected.select_v(qj.rotate_inverse(n2), c.n2);
        // Lanes not corrected recompute the same bits from the same pointers.
        dn = n1 - n2;
        dn_n = dn.dot(n_c);
        dn_perp = dn - n_c * dn_n;
    }
    if model.twisting.on() {
        // Trapezoid rule over the step, with ω(t+dt) predicted from the old torques.
        let w_new = delta_omega + delta_torque_old * F::splat(dt / inertia);
        c.twist = c.twist + F::splat(0.5 * dt) * (delta_omega.dot(c.normal_prev) + w_new.dot(n_c));
        if model.twisting == Law::Inelastic {
            let crit = F::splat(k.crit_twist);
            let over = c.twist.abs().gt(crit);
            if over.any() {
                out.twisting = F::splat(k.k_twist) * crit * (c.twist.abs() - crit);
                out.twisted = over.bits();
                c.twist = over.select(c.twist.gt(zero).select(crit, -crit), c.twist);
            }
        }
    }
    c.normal_prev = n_c;
    // Sliding force and torques, rolling and twisting torques (§5): `tangential_forces`.
    if model.sliding.on() {
        let ks_r2 = F::splat(k.k_slide * k.radius * k.radius);
        out.force_i = out.force_i + dn_perp * (ks_r2 * inv_d * dn_n);
        out.torque_i = out.torque_i - n1.cross(dn_perp) * ks_r2;
        out.torque_j = out.torque_j + n2.cross(dn_perp) * ks_r2;
    }
    if model.rolling.on() {
        let t = n1.cross(n2) * F::splat(k.k_roll * k.reduced_radius * k.reduced_radius);
        out.torque_i = out.torque_i - t;
        out.torque_j = out.torque_j + t;
    }
    if model.twisting.on() {
        let t = n_c * (F::splat(k.k_twist) * c.twist);
        out.torque_i = out.torque_i - t;
        out.torque_j = out.torque_j + t;
    }
    out
}
