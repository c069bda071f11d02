//! One number per lane: [`Pack`], `WIDTH` `f64`s of `WIDTH` vehicles side by
//! side, and [`Mask`], one flag per lane.
//!
//! Every operation is an element-wise loop of fixed length, always inlined,
//! so that inside the kernels (compiled once for the baseline target and once
//! with AVX2/FMA, see `dispatch.rs`) each line of filter arithmetic becomes a
//! few vector instructions. Each lane computes exactly what the scalar code
//! computes for its vehicle: the same IEEE operations in the same order (no
//! fused multiply-add, no reassociation; Rust never contracts `a * b + c`).
//!
//! A [`Mask`] lane is a 64-bit word of all ones or all zeros, the form a
//! vector comparison produces and a blend consumes, so that comparisons,
//! their conjunctions and selections stay in vector registers. (An array of
//! `bool`s, as masks were first, costs a pack-to-bytes conversion after
//! every comparison and a bytes-to-pack one before every selection.)

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Vehicles per block: one AVX2 register of `f64`. (Blocks of 8, two AVX2
/// registers a pack, measured 12 % slower per lane-step for IMCC-AICKF: a
/// 3×3 matrix of packs then needs 18 of the 16 registers, and the kernel
/// spills more.)
pub const WIDTH: usize = 4;

/// One `f64` per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(32))]
pub(crate) struct Pack(pub(crate) [f64; WIDTH]);

/// One flag per lane: all 64 bits set, or none.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C, align(32))]
pub(crate) struct Mask([u64; WIDTH]);

/// The mask word of a flag.
#[inline(always)]
const fn word(flag: bool) -> u64 {
    (flag as u64).wrapping_neg()
}

impl Pack {
    /// Every lane `value`.
    #[inline(always)]
    pub(crate) fn splat(value: f64) -> Self {
        Self([value; WIDTH])
    }

    /// Every lane zero.
    #[inline(always)]
    pub(crate) fn zero() -> Self {
        Self::splat(0.0)
    }

    /// `f` of each lane.
    #[inline(always)]
    pub(crate) fn map(self, f: impl Fn(f64) -> f64) -> Self {
        let mut out = self.0;
        for value in &mut out {
            *value = f(*value);
        }
        Self(out)
    }

    /// `f` of each pair of lanes.
    #[inline(always)]
    pub(crate) fn zip(self, other: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        let mut out = self.0;
        for (value, o) in out.iter_mut().zip(other.0) {
            *value = f(*value, o);
        }
        Self(out)
    }

    /// `predicate` of each pair of lanes.
    #[inline(always)]
    pub(crate) fn test(self, other: Self, predicate: impl Fn(f64, f64) -> bool) -> Mask {
        let mut out = [0; WIDTH];
        for ((flag, a), b) in out.iter_mut().zip(self.0).zip(other.0) {
            *flag = word(predicate(a, b));
        }
        Mask(out)
    }

    /// IEEE square root of each lane.
    #[inline(always)]
    pub(crate) fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }

    /// `f64::abs` of each lane.
    #[inline(always)]
    pub(crate) fn abs(self) -> Self {
        self.map(f64::abs)
    }

    /// `f64::signum` of each lane (±1 by the sign bit, NaN for NaN).
    #[inline(always)]
    pub(crate) fn signum(self) -> Self {
        self.map(f64::signum)
    }

    /// `f64::tan` of each lane (the C library's, lane by lane).
    #[inline(always)]
    pub(crate) fn tan(self) -> Self {
        let mut out = self.0;
        for value in &mut out {
            *value = value.tan();
        }
        Self(out)
    }

    /// `f64::exp` of each lane (the C library's, lane by lane).
    #[inline(always)]
    pub(crate) fn exp(self) -> Self {
        let mut out = self.0;
        for value in &mut out {
            *value = value.exp();
        }
        Self(out)
    }

    /// `f64::max` of each pair of lanes.
    #[inline(always)]
    pub(crate) fn max(self, other: Self) -> Self {
        self.zip(other, f64::max)
    }

    /// `f64::min` of each pair of lanes.
    #[inline(always)]
    pub(crate) fn min(self, other: Self) -> Self {
        self.zip(other, f64::min)
    }

    /// The smaller of each pair of lanes, neither NaN.
    #[inline(always)]
    pub(crate) fn min_ordered(self, other: Self) -> Self {
        Self::select(other.lt(self), other, self)
    }

    /// The larger of each pair of lanes, neither NaN.
    #[inline(always)]
    pub(crate) fn max_ordered(self, other: Self) -> Self {
        Self::select(self.lt(other), other, self)
    }

    /// Lanes where `self > other`.
    #[inline(always)]
    pub(crate) fn gt(self, other: Self) -> Mask {
        self.test(other, |a, b| a > b)
    }

    /// Lanes where `self ≥ other`.
    #[inline(always)]
    pub(crate) fn ge(self, other: Self) -> Mask {
        self.test(other, |a, b| a >= b)
    }

    /// Lanes where `self ≤ other`.
    #[inline(always)]
    pub(crate) fn le(self, other: Self) -> Mask {
        self.test(other, |a, b| a <= b)
    }

    /// Lanes where `self < other`.
    #[inline(always)]
    pub(crate) fn lt(self, other: Self) -> Mask {
        self.test(other, |a, b| a < b)
    }

    /// Lanes that are finite.
    #[inline(always)]
    pub(crate) fn finite(self) -> Mask {
        // |a| < ∞ is false for ±∞ and NaN, as `is_finite` is.
        self.test(self, |a, _| a.abs() < f64::INFINITY)
    }

    /// `if mask { yes } else { no }` per lane, bit for bit.
    #[inline(always)]
    pub(crate) fn select(mask: Mask, yes: Self, no: Self) -> Self {
        let mut out = no.0;
        for ((value, y), m) in out.iter_mut().zip(yes.0).zip(mask.0) {
            // On the sign bit, as a blend instruction reads the mask.
            if (m as i64) < 0 {
                *value = y;
            }
        }
        Self(out)
    }
}

impl Mask {
    /// Every lane `value`.
    #[inline(always)]
    pub(crate) fn splat(value: bool) -> Self {
        Self([word(value); WIDTH])
    }

    /// Lane `lane`'s flag.
    #[inline(always)]
    pub(crate) fn get(self, lane: usize) -> bool {
        self.0[lane] != 0
    }

    /// Sets lane `lane`'s flag.
    #[inline(always)]
    pub(crate) fn set(&mut self, lane: usize, value: bool) {
        self.0[lane] = word(value);
    }

    /// The flags, lane by lane.
    #[inline(always)]
    pub(crate) fn flags(self) -> [bool; WIDTH] {
        self.0.map(|m| m != 0)
    }

    /// Whether any lane is set.
    #[inline(always)]
    pub(crate) fn any(self) -> bool {
        self.0.iter().fold(0, |any, m| any | m) != 0
    }
}

macro_rules! lanewise {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for Pack {
            type Output = Pack;
            #[inline(always)]
            fn $method(self, other: Pack) -> Pack {
                let mut out = self.0;
                for (value, o) in out.iter_mut().zip(other.0) {
                    *value $op o;
                }
                Pack(out)
            }
        }
    };
}

lanewise!(Add, add, +=);
lanewise!(Sub, sub, -=);
lanewise!(Mul, mul, *=);
lanewise!(Div, div, /=);

impl Neg for Pack {
    type Output = Pack;
    #[inline(always)]
    fn neg(self) -> Pack {
        self.map(|v| -v)
    }
}

impl BitAnd for Mask {
    type Output = Mask;
    #[inline(always)]
    fn bitand(self, other: Mask) -> Mask {
        let mut out = self.0;
        for (m, o) in out.iter_mut().zip(other.0) {
            *m &= o;
        }
        Mask(out)
    }
}

impl BitOr for Mask {
    type Output = Mask;
    #[inline(always)]
    fn bitor(self, other: Mask) -> Mask {
        let mut out = self.0;
        for (m, o) in out.iter_mut().zip(other.0) {
            *m |= o;
        }
        Mask(out)
    }
}

impl Not for Mask {
    type Output = Mask;
    #[inline(always)]
    fn not(self) -> Mask {
        let mut out = self.0;
        for m in &mut out {
            *m = !*m;
        }
        Mask(out)
    }
}
