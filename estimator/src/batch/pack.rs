//! One number per lane: [`Pack`], `WIDTH` `f64`s of `WIDTH` vehicles side by
//! side, and [`Mask`], one `bool` per lane.
//!
//! Every operation is an element-wise loop of fixed length, always inlined,
//! so that inside the kernels (compiled once for the baseline target and once
//! with AVX2/FMA, see `kernel.rs`) each line of filter arithmetic becomes a
//! few vector instructions. Each lane computes exactly what the scalar code
//! computes for its vehicle: the same IEEE operations in the same order (no
//! fused multiply-add, no reassociation; Rust never contracts `a * b + c`).

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Vehicles per block: one AVX-512 register, two AVX2 registers of `f64`.
pub const WIDTH: usize = 8;

/// One `f64` per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Pack(pub(crate) [f64; WIDTH]);

/// One `bool` per lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Mask(pub(crate) [bool; WIDTH]);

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
        let mut out = [false; WIDTH];
        for ((flag, a), b) in out.iter_mut().zip(self.0).zip(other.0) {
            *flag = predicate(a, b);
        }
        Mask(out)
    }

    /// IEEE square root of each lane.
    #[inline(always)]
    pub(crate) fn sqrt(self) -> Self {
        self.map(f64::sqrt)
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

    /// Lanes where `self > other`.
    #[inline(always)]
    pub(crate) fn gt(self, other: Self) -> Mask {
        self.test(other, |a, b| a > b)
    }

    /// Lanes where `self ≤ other`.
    #[inline(always)]
    pub(crate) fn le(self, other: Self) -> Mask {
        self.test(other, |a, b| a <= b)
    }

    /// Lanes that are finite.
    #[inline(always)]
    pub(crate) fn finite(self) -> Mask {
        self.test(self, |a, _| a.is_finite())
    }

    /// `if mask { yes } else { no }` per lane.
    #[inline(always)]
    pub(crate) fn select(mask: Mask, yes: Self, no: Self) -> Self {
        let mut out = no.0;
        for ((value, y), m) in out.iter_mut().zip(yes.0).zip(mask.0) {
            if m {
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
        Self([value; WIDTH])
    }

    /// Whether any lane is set.
    #[inline(always)]
    pub(crate) fn any(self) -> bool {
        self.0.iter().any(|m| *m)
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
