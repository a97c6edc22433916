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

use super::Contact;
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
    fn to_bits(self) -> Self::Bits;
    fn from_bits(b: Self::Bits) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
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
    fn to_bits(self) -> u64 {
        f64::to_bits(self)
    }
    #[inline(always)]
    fn from_bits(b: u64) -> f64 {
        f64::from_bits(b)
    }
    #[inline(always)]
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> f64 {
        f64::abs(self)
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
    fn to_bits(self) -> u32 {
        f32::to_bits(self)
    }
    #[inline(always)]
    fn from_bits(b: u32) -> f32 {
        f32::from_bits(b)
    }
    #[inline(always)]
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> f32 {
        f32::abs(self)
    }
    #[inline(always)]
    fn top_bit(b: u32) -> u32 {
        b >> 31
    }
}

/// Lanes of `A`'s numbers, and of its masks.
type Ln<A> = [<A as Arch>::E; LANES];
type Mk<A> = [<<A as Arch>::E as Real>::Bits; LANES];

/// How a lane operation is done: the plain loop (which the compiler vectorises as it
/// can), or AVX2 / AVX-512 instructions that do exactly the IEEE operation of each lane
/// (`vaddpd`, `vmulpd`, `vdivpd`, `vsqrtpd`, ordered quiet compares, blends; their `ps`
/// twins for f32). Only these go through the trait; the rest of the law is the same code
/// for every `Arch`, and `E` says whether its lanes are f64 or f32.
pub(crate) trait Arch: Copy {
    type E: Real;
    #[inline(always)]
    fn add(a: Ln<Self>, b: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| a[l] + b[l])
    }
    #[inline(always)]
    fn sub(a: Ln<Self>, b: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| a[l] - b[l])
    }
    #[inline(always)]
    fn mul(a: Ln<Self>, b: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| a[l] * b[l])
    }
    #[inline(always)]
    fn div(a: Ln<Self>, b: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| a[l] / b[l])
    }
    #[inline(always)]
    fn sqrt(a: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| a[l].sqrt())
    }
    /// All ones where a < b (false for NaN, as Rust's `<`).
    #[inline(always)]
    fn lt(a: Ln<Self>, b: Ln<Self>) -> Mk<Self> {
        std::array::from_fn(|l| if a[l] < b[l] { Self::E::TRUE } else { Default::default() })
    }
    #[inline(always)]
    fn ge(a: Ln<Self>, b: Ln<Self>) -> Mk<Self> {
        std::array::from_fn(|l| if a[l] >= b[l] { Self::E::TRUE } else { Default::default() })
    }
    #[inline(always)]
    fn eq(a: Ln<Self>, b: Ln<Self>) -> Mk<Self> {
        std::array::from_fn(|l| if a[l] == b[l] { Self::E::TRUE } else { Default::default() })
    }
    /// `a` where the mask is all ones, `b` where it is zero.
    #[inline(always)]
    fn select(m: Mk<Self>, a: Ln<Self>, b: Ln<Self>) -> Ln<Self> {
        std::array::from_fn(|l| Self::E::from_bits((a[l].to_bits() & m[l]) | (b[l].to_bits() & !m[l])))
    }
}

/// The plain loops: the generic build, and any target.
#[derive(Clone, Copy)]
pub(crate) struct Plain;
impl Arch for Plain {
    type E = f64;
}

/// The plain loops on f32 lanes (`mixed`'s contact math on the generic build).
#[derive(Clone, Copy)]
pub(crate) struct Plain32;
impl Arch for Plain32 {
    type E = f32;
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx2x32, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Arch, LANES};
    use std::arch::x86_64::*;

    /// AVX2: two 256-bit registers per lane set. Only inside functions built with
    /// `target_feature(enable = "avx2")`, on a machine that has it.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2;

    macro_rules! avx2_binop {
        ($name:ident, $intr:ident) => {
            #[inline(always)]
            fn $name(a: [f64; LANES], b: [f64; LANES]) -> [f64; LANES] {
                let mut o = [0.0; LANES];
                // SAFETY: LANES = 8 f64 are two unaligned 256-bit loads and stores;
                // this type is used only where AVX2 is enabled and present.
                unsafe {
                    for h in 0..2 {
                        let (x, y) = (_mm256_loadu_pd(a.as_ptr().add(4 * h)), _mm256_loadu_pd(b.as_ptr().add(4 * h)));
                        _mm256_storeu_pd(o.as_mut_ptr().add(4 * h), $intr(x, y));
                    }
                }
                o
            }
        };
    }
    macro_rules! avx2_cmp {
        ($name:ident, $pred:ident) => {
            #[inline(always)]
            fn $name(a: [f64; LANES], b: [f64; LANES]) -> [u64; LANES] {
                let mut o = [0u64; LANES];
                // SAFETY: as above.
                unsafe {
                    for h in 0..2 {
                        let (x, y) = (_mm256_loadu_pd(a.as_ptr().add(4 * h)), _mm256_loadu_pd(b.as_ptr().add(4 * h)));
                        let m = _mm256_castpd_si256(_mm256_cmp_pd::<$pred>(x, y));
                        _mm256_storeu_si256(o.as_mut_ptr().add(4 * h) as *mut __m256i, m);
                    }
                }
                o
            }
        };
    }
    impl Arch for Avx2 {
        type E = f64;
        avx2_binop!(add, _mm256_add_pd);
        avx2_binop!(sub, _mm256_sub_pd);
        avx2_binop!(mul, _mm256_mul_pd);
        avx2_binop!(div, _mm256_div_pd);
        avx2_cmp!(lt, _CMP_LT_OQ);
        avx2_cmp!(ge, _CMP_GE_OQ);
        avx2_cmp!(eq, _CMP_EQ_OQ);
        #[inline(always)]
        fn sqrt(a: [f64; LANES]) -> [f64; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above.
            unsafe {
                for h in 0..2 {
                    _mm256_storeu_pd(o.as_mut_ptr().add(4 * h), _mm256_sqrt_pd(_mm256_loadu_pd(a.as_ptr().add(4 * h))));
                }
            }
            o
        }
        #[inline(always)]
        fn select(m: [u64; LANES], a: [f64; LANES], b: [f64; LANES]) -> [f64; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above; the mask lanes are all ones or zero, so blendv's sign
            // test picks whole lanes.
            unsafe {
                for h in 0..2 {
                    let k = _mm256_castsi256_pd(_mm256_loadu_si256(m.as_ptr().add(4 * h) as *const __m256i));
                    let (x, y) = (_mm256_loadu_pd(a.as_ptr().add(4 * h)), _mm256_loadu_pd(b.as_ptr().add(4 * h)));
                    _mm256_storeu_pd(o.as_mut_ptr().add(4 * h), _mm256_blendv_pd(y, x, k));
                }
            }
            o
        }
    }

    /// AVX-512 (F, DQ): one 512-bit register per lane set. Only inside functions built
    /// with `target_feature(enable = "avx512f,avx512dq,avx512vl")`, on a machine that has it.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx512;

    /// A binary operation whose `LANES` lanes are one register: load both, `$intr`,
    /// store (AVX-512 on 8 f64, AVX2 on 8 f32).
    macro_rules! one_register_binop {
        ($name:ident, $intr:ident, $t:ty, $load:ident, $store:ident) => {
            #[inline(always)]
            fn $name(a: [$t; LANES], b: [$t; LANES]) -> [$t; LANES] {
                let mut o = [0.0; LANES];
                // SAFETY: LANES lanes of $t are one unaligned register's load or store;
                // the type implementing this is used only where its instruction set is
                // enabled and present.
                unsafe { $store(o.as_mut_ptr(), $intr($load(a.as_ptr()), $load(b.as_ptr()))) };
                o
            }
        };
    }
    macro_rules! avx512_binop {
        ($name:ident, $intr:ident) => {
            one_register_binop!($name, $intr, f64, _mm512_loadu_pd, _mm512_storeu_pd);
        };
    }
    macro_rules! avx512_cmp {
        ($name:ident, $pred:ident) => {
            #[inline(always)]
            fn $name(a: [f64; LANES], b: [f64; LANES]) -> [u64; LANES] {
                let mut o = [0u64; LANES];
                // SAFETY: as above.
                unsafe {
                    let k = _mm512_cmp_pd_mask::<$pred>(_mm512_loadu_pd(a.as_ptr()), _mm512_loadu_pd(b.as_ptr()));
                    _mm512_storeu_si512(o.as_mut_ptr() as *mut __m512i, _mm512_movm_epi64(k));
                }
                o
            }
        };
    }
    impl Arch for Avx512 {
        type E = f64;
        avx512_binop!(add, _mm512_add_pd);
        avx512_binop!(sub, _mm512_sub_pd);
        avx512_binop!(mul, _mm512_mul_pd);
        avx512_binop!(div, _mm512_div_pd);
        avx512_cmp!(lt, _CMP_LT_OQ);
        avx512_cmp!(ge, _CMP_GE_OQ);
        avx512_cmp!(eq, _CMP_EQ_OQ);
        #[inline(always)]
        fn sqrt(a: [f64; LANES]) -> [f64; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above.
            unsafe { _mm512_storeu_pd(o.as_mut_ptr(), _mm512_sqrt_pd(_mm512_loadu_pd(a.as_ptr()))) };
            o
        }
        #[inline(always)]
        fn select(m: [u64; LANES], a: [f64; LANES], b: [f64; LANES]) -> [f64; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above.
            unsafe {
                let k = _mm512_movepi64_mask(_mm512_loadu_si512(m.as_ptr() as *const __m512i));
                _mm512_storeu_pd(
                    o.as_mut_ptr(),
                    _mm512_mask_blend_pd(k, _mm512_loadu_pd(b.as_ptr()), _mm512_loadu_pd(a.as_ptr())),
                );
            }
            o
        }
    }
    /// AVX2 on f32 lanes: one 256-bit register per lane set (`mixed`'s contact math).
    /// Only inside functions built with `target_feature(enable = "avx2")` (AVX-512
    /// implies it), on a machine that has it.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2x32;

    macro_rules! avx2x32_binop {
        ($name:ident, $intr:ident) => {
            one_register_binop!($name, $intr, f32, _mm256_loadu_ps, _mm256_storeu_ps);
        };
    }
    macro_rules! avx2x32_cmp {
        ($name:ident, $pred:ident) => {
            #[inline(always)]
            fn $name(a: [f32; LANES], b: [f32; LANES]) -> [u32; LANES] {
                let mut o = [0u32; LANES];
                // SAFETY: as above.
                unsafe {
                    let m = _mm256_castps_si256(_mm256_cmp_ps::<$pred>(
                        _mm256_loadu_ps(a.as_ptr()),
                        _mm256_loadu_ps(b.as_ptr()),
                    ));
                    _mm256_storeu_si256(o.as_mut_ptr() as *mut __m256i, m);
                }
                o
            }
        };
    }
    impl Arch for Avx2x32 {
        type E = f32;
        avx2x32_binop!(add, _mm256_add_ps);
        avx2x32_binop!(sub, _mm256_sub_ps);
        avx2x32_binop!(mul, _mm256_mul_ps);
        avx2x32_binop!(div, _mm256_div_ps);
        avx2x32_cmp!(lt, _CMP_LT_OQ);
        avx2x32_cmp!(ge, _CMP_GE_OQ);
        avx2x32_cmp!(eq, _CMP_EQ_OQ);
        #[inline(always)]
        fn sqrt(a: [f32; LANES]) -> [f32; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above.
            unsafe { _mm256_storeu_ps(o.as_mut_ptr(), _mm256_sqrt_ps(_mm256_loadu_ps(a.as_ptr()))) };
            o
        }
        #[inline(always)]
        fn select(m: [u32; LANES], a: [f32; LANES], b: [f32; LANES]) -> [f32; LANES] {
            let mut o = [0.0; LANES];
            // SAFETY: as above; the mask lanes are all ones or zero.
            unsafe {
                let k = _mm256_castsi256_ps(_mm256_loadu_si256(m.as_ptr() as *const __m256i));
                _mm256_storeu_ps(
                    o.as_mut_ptr(),
                    _mm256_blendv_ps(_mm256_loadu_ps(b.as_ptr()), _mm256_loadu_ps(a.as_ptr()), k),
                );
            }
            o
        }
    }
}

/// Contacts per batch: one AVX-512 register of f64, two of AVX2, four of SSE2.
pub(crate) const LANES: usize = 8;

/// `LANES` numbers of `A` (f64 or f32).
#[derive(Clone, Copy)]
pub(crate) struct F<A: Arch>(pub(crate) Ln<A>, PhantomData<A>);
/// A lane mask: all ones where true.
#[derive(Clone, Copy)]
pub(crate) struct M<A: Arch>(Mk<A>);

macro_rules! lanewise {
    (|$l:ident| $body:expr) => {
        F(std::array::from_fn(|$l: usize| $body), PhantomData)
    };
}

impl<A: Arch> F<A> {
    #[inline(always)]
    pub(crate) fn splat(v: f64) -> F<A> {
        F([A::E::of(v); LANES], PhantomData)
    }
    /// Lanes from f64 values (rounded to nearest where `A`'s lanes are f32).
    #[inline(always)]
    pub(crate) fn of(v: [f64; LANES]) -> F<A> {
        lanewise!(|l| A::E::of(v[l]))
    }
    /// Lane `l` as f64 (exact).
    #[inline(always)]
    pub(crate) fn at(&self, l: usize) -> f64 {
        self.0[l].into()
    }
    #[inline(always)]
    fn sqrt(self) -> F<A> {
        F(A::sqrt(self.0), PhantomData)
    }
    #[inline(always)]
    fn abs(self) -> F<A> {
        lanewise!(|l| self.0[l].abs())
    }
    #[inline(always)]
    fn lt(self, o: F<A>) -> M<A> {
        M(A::lt(self.0, o.0))
    }
    #[inline(always)]
    fn gt(self, o: F<A>) -> M<A> {
        o.lt(self)
    }
    #[inline(always)]
    fn ge(self, o: F<A>) -> M<A> {
        M(A::ge(self.0, o.0))
    }
    #[inline(always)]
    fn eq(self, o: F<A>) -> M<A> {
        M(A::eq(self.0, o.0))
    }
}

impl<A: Arch> M<A> {
    #[inline(always)]
    fn none() -> M<A> {
        M([Default::default(); LANES])
    }
    #[inline(always)]
    fn and(self, o: M<A>) -> M<A> {
        M(std::array::from_fn(|l| self.0[l] & o.0[l]))
    }
    #[inline(always)]
    fn or(self, o: M<A>) -> M<A> {
        M(std::array::from_fn(|l| self.0[l] | o.0[l]))
    }
    #[inline(always)]
    fn not(self) -> M<A> {
        M(std::array::from_fn(|l| !self.0[l]))
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().fold(Default::default(), |a: <A::E as Real>::Bits, &b| a | b) != Default::default()
    }
    /// Whether lane l is set.
    #[inline(always)]
    fn get(self, l: usize) -> bool {
        self.0[l] != Default::default()
    }
    /// Bit l set where lane l is.
    #[inline(always)]
    fn bits(self) -> u32 {
        (0..LANES).fold(0, |a, l| a | (A::E::top_bit(self.0[l]) << l))
    }
    /// `a` where the mask is set, `b` elsewhere (bit for bit).
    #[inline(always)]
    fn select(self, a: F<A>, b: F<A>) -> F<A> {
        F(A::select(self.0, a.0, b.0), PhantomData)
    }
    #[inline(always)]
    fn select_v(self, a: V<A>, b: V<A>) -> V<A> {
        V { x: self.select(a.x, b.x), y: self.select(a.y, b.y), z: self.select(a.z, b.z) }
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident) => {
        impl<A: Arch> $tr for F<A> {
            type Output = F<A>;
            #[inline(always)]
            fn $f(self, o: F<A>) -> F<A> {
                F(A::$f(self.0, o.0), PhantomData)
            }
        }
    };
}
binop!(Add, add);
binop!(Sub, sub);
binop!(Mul, mul);
binop!(Div, div);

impl<A: Arch> Neg for F<A> {
    type Output = F<A>;
    #[inline(always)]
    fn neg(self) -> F<A> {
        lanewise!(|l| -self.0[l])
    }
}

/// `LANES` vectors, as [`V3`] does them.
#[derive(Clone, Copy)]
pub(crate) struct V<A: Arch> {
    pub(crate) x: F<A>,
    pub(crate) y: F<A>,
    pub(crate) z: F<A>,
}

impl<A: Arch> V<A> {
    #[inline(always)]
    fn zero() -> V<A> {
        V { x: F::splat(0.0), y: F::splat(0.0), z: F::splat(0.0) }
    }
    #[inline(always)]
    pub(crate) fn gather(f: impl Fn(usize) -> V3) -> V<A> {
        let v: [V3; LANES] = std::array::from_fn(f);
        V { x: lanewise!(|l| A::E::of(v[l].x)), y: lanewise!(|l| A::E::of(v[l].y)), z: lanewise!(|l| A::E::of(v[l].z)) }
    }
    #[inline(always)]
    pub(crate) fn lane(&self, l: usize) -> V3 {
        V3::new(self.x.at(l), self.y.at(l), self.z.at(l))
    }
    #[inline(always)]
    fn dot(self, o: V<A>) -> F<A> {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn cross(self, o: V<A>) -> V<A> {
        V { x: self.y * o.z - self.z * o.y, y: self.z * o.x - self.x * o.z, z: self.x * o.y - self.y * o.x }
    }
    #[inline(always)]
    pub(crate) fn norm2(self) -> F<A> {
        self.dot(self)
    }
    #[inline(always)]
    fn norm(self) -> F<A> {
        self.norm2().sqrt()
    }
    #[inline(always)]
    fn normalized(self) -> V<A> {
        self / self.norm()
    }
}

impl<A: Arch> Add for V<A> {
    type Output = V<A>;
    #[inline(always)]
    fn add(self, o: V<A>) -> V<A> {
        V { x: self.x + o.x, y: self.y + o.y, z: self.z + o.z }
    }
}
impl<A: Arch> Sub for V<A> {
    type Output = V<A>;
    #[inline(always)]
    fn sub(self, o: V<A>) -> V<A> {
        V { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
}
impl<A: Arch> Neg for V<A> {
    type Output = V<A>;
    #[inline(always)]
    fn neg(self) -> V<A> {
        V { x: -self.x, y: -self.y, z: -self.z }
    }
}
impl<A: Arch> Mul<F<A>> for V<A> {
    type Output = V<A>;
    #[inline(always)]
    fn mul(self, s: F<A>) -> V<A> {
        V { x: self.x * s, y: self.y * s, z: self.z * s }
    }
}
impl<A: Arch> Div<F<A>> for V<A> {
    type Output = V<A>;
    #[inline(always)]
    fn div(self, s: F<A>) -> V<A> {
        V { x: self.x / s, y: self.y / s, z: self.z / s }
    }
}

/// `LANES` quaternions, rotating as [`Quat`] does.
#[derive(Clone, Copy)]
pub(crate) struct Q<A: Arch> {
    w: F<A>,
    u: V<A>,
}

impl<A: Arch> Q<A> {
    #[inline(always)]
    pub(crate) fn gather(f: impl Fn(usize) -> Quat) -> Q<A> {
        let q: [Quat; LANES] = std::array::from_fn(f);
        Q {
            w: lanewise!(|l| A::E::of(q[l].w)),
            u: V {
                x: lanewise!(|l| A::E::of(q[l].x)),
                y: lanewise!(|l| A::E::of(q[l].y)),
                z: lanewise!(|l| A::E::of(q[l].z)),
            },
        }
    }
    #[inline(always)]
    fn rotate(self, v: V<A>) -> V<A> {
        let t = self.u.cross(v) * F::splat(2.0);
        v + t * self.w + self.u.cross(t)
    }
    #[inline(always)]
    fn rotate_inverse(self, v: V<A>) -> V<A> {
        Q { w: self.w, u: -self.u }.rotate(v)
    }
    #[inline(always)]
    pub(crate) fn lane(&self, l: usize) -> Quat {
        Quat { w: self.w.at(l), x: self.u.x.at(l), y: self.u.y.at(l), z: self.u.z.at(l) }
    }
    /// [`Quat::from_rotation_vector`], lane by lane: the series where the angle is
    /// below 1e-5, libm's cos and sin (one lane at a time) where it is not.
    #[inline(always)]
    pub(crate) fn from_rotation_vector(theta: V<A>) -> Q<A> {
        let angle = theta.norm();
        let half = F::splat(0.5) * angle;
        let h2 = half * half;
        let one = F::splat(1.0);
        let mut c = one - h2 * F::splat(0.5) + h2 * h2 / F::splat(24.0);
        let mut s_over_angle = F::splat(0.5) * (one - h2 / F::splat(6.0) + h2 * h2 / F::splat(120.0));
        let large = angle.lt(F::splat(1e-5)).not();
        if large.any() {
            for l in 0..LANES {
                if large.get(l) {
                    c.0[l] = A::E::of(libm::cos(half.at(l)));
                    s_over_angle.0[l] = A::E::of(libm::sin(half.at(l)) / angle.at(l));
                }
            }
        }
        Q { w: c, u: theta * s_over_angle }
    }
    /// [`Quat::then_after`]: the rotation `o` followed by `self`.
    #[inline(always)]
    pub(crate) fn then_after(self, o: Q<A>) -> Q<A> {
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
    pub(crate) fn normalized(self) -> Q<A> {
        let n = (self.w * self.w + self.u.x * self.u.x + self.u.y * self.u.y + self.u.z * self.u.z).sqrt();
        Q { w: self.w / n, u: V { x: self.u.x / n, y: self.u.y / n, z: self.u.z / n } }
    }
}

/// The state of `LANES` contacts ([`Contact`] without the monomer ids).
#[derive(Clone, Copy)]
pub(crate) struct ContactLanes<A: Arch> {
    pub(crate) n1: V<A>,
    pub(crate) n2: V<A>,
    pub(crate) twist: F<A>,
    pub(crate) delta_prev: F<A>,
    pub(crate) normal_prev: V<A>,
    pub(crate) y_prev: F<A>,
}

impl<A: Arch> ContactLanes<A> {
    #[inline(always)]
    pub(crate) fn gather(c: &[&Contact; LANES]) -> ContactLanes<A> {
        ContactLanes {
            n1: V::gather(|l| c[l].n1),
            n2: V::gather(|l| c[l].n2),
            twist: lanewise!(|l| A::E::of(c[l].twist)),
            delta_prev: lanewise!(|l| A::E::of(c[l].delta_prev)),
            normal_prev: V::gather(|l| c[l].normal_prev),
            y_prev: lanewise!(|l| A::E::of(c[l].y_prev)),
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

/// What `LANES` contacts put out: forces, torques, whether each broke, and each lane's
/// losses (added to the books by the caller, lane by lane, where `slid`, `rolled`,
/// `twisted` have the lane's bit).
pub(crate) struct PairLanes<A: Arch> {
    /// Bit l set: lane l broke.
    pub(crate) broke: u32,
    pub(crate) force_i: V<A>,
    pub(crate) torque_i: V<A>,
    pub(crate) torque_j: V<A>,
    pub(crate) damping: F<A>,
    pub(crate) sliding: F<A>,
    /// Bit l set: lane l slid (its `sliding` loss is booked); likewise below.
    pub(crate) slid: u32,
    pub(crate) rolling: F<A>,
    pub(crate) rolled: u32,
    pub(crate) twisting: F<A>,
    pub(crate) twisted: u32,
    /// Bit l set: lane l's pointers were moved onto a limit (stored n1, n2 change).
    pub(crate) corrected: u32,
}

/// h(t) and h'(t) of [`crate::jkr`], lane by lane.
#[inline(always)]
fn jkr_h<A: Arch>(t: F<A>) -> (F<A>, F<A>) {
    let a = F::splat(Y_BREAK);
    let p = F::splat(18.0) * a * a + F::splat(12.0) * a * t + F::splat(3.0) * t * t;
    let sp = p.sqrt();
    (t * sp, (F::splat(2.0) * p + t * (F::splat(12.0) * a + F::splat(6.0) * t)) / (F::splat(2.0) * sp))
}

/// [`crate::jkr::jkr_sqrt_radius_ratio_near`], lane by lane: the same iterates, a lane
/// leaving the Newton loop where the scalar solve leaves it.
#[inline(always)]
fn jkr_sqrt_radius_ratio_near<A: Arch>(delta_over_delta0: F<A>, y_guess: F<A>) -> F<A> {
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
fn alpha<A: Arch>(n: V<A>, d: V<A>) -> F<A> {
    let d2 = d.norm2();
    let nd = n.dot(d);
    d2.eq(F::splat(0.0)).select(F::splat(1.0), F::splat(1.0) / (F::splat(1.0) - nd * nd / d2))
}

/// [`super::pair_contact`] with `Pass::Step` on `LANES` contacts. `c` is updated in
/// every lane; lanes that broke (`broke`) must be discarded and given to the scalar law.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact_step<A: Arch>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    xi: V<A>,
    xj: V<A>,
    qi: Q<A>,
    qj: Q<A>,
    delta_omega: V<A>,
    delta_torque_old: V<A>,
    c: &mut ContactLanes<A>,
) -> PairLanes<A> {
    let (dvec, d, delta) = separation(k, xi, xj);
    pair_contact_at(k, model, dt, inertia, dvec, d, delta, qi, qj, delta_omega, delta_torque_old, c)
}

/// The line of centres x_i − x_j, its length d and the overlap δ = 2r − d, lane by lane.
#[inline(always)]
pub(crate) fn separation<A: Arch>(k: &ContactConstants, xi: V<A>, xj: V<A>) -> (V<A>, F<A>, F<A>) {
    let dvec = xi - xj;
    let d = dvec.norm();
    (dvec, d, F::splat(2.0 * k.radius) - d)
}

/// The `mixed` precision's step pass on `LANES` contacts (docs/gpu.md's definition, as
/// the GPU's mixed mode): the separation and the overlap in f64 (`A`), what follows in
/// f32 (`B`); the stored state and the outputs are rounded to f32 and read back as f64.
/// `broke` is decided in f64, so that the f64 scalar law the caller hands a breaking
/// contact to agrees with it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact_step_mixed<A: Arch<E = f64>, B: Arch<E = f32>>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    xi: V<A>,
    xj: V<A>,
    qi: Q<B>,
    qj: Q<B>,
    delta_omega: V<B>,
    delta_torque_old: V<B>,
    c: &mut ContactLanes<B>,
) -> PairLanes<B> {
    let (dvec, d, delta) = separation(k, xi, xj);
    let broke = delta.lt(F::splat(-k.delta_c)).bits();
    let v = |x: V<A>| V { x: F::of(x.x.0), y: F::of(x.y.0), z: F::of(x.z.0) };
    let mut out = pair_contact_at(
        k,
        model,
        dt,
        inertia,
        v(dvec),
        F::of(d.0),
        F::of(delta.0),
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
fn pair_contact_at<A: Arch>(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    dvec: V<A>,
    d: F<A>,
    delta: F<A>,
    qi: Q<A>,
    qj: Q<A>,
    delta_omega: V<A>,
    delta_torque_old: V<A>,
    c: &mut ContactLanes<A>,
) -> PairLanes<A> {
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
