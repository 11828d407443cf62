//! N values side by side, one per vehicle ("lanes"): what the plant's RK4 step and the
//! rotor allocation are written over once, run with N = 1 for one vehicle and N = 8 for a
//! batch (where the compiler makes each lane-wise operation one vector instruction). Each
//! operation is the scalar one, lane by lane, so a lane computes what one vehicle alone does,
//! to the bit.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// N values, one per vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(transparent)]
pub struct L<const N: usize>(pub [f64; N]);

impl<const N: usize> L<N> {
    #[inline(always)]
    pub fn splat(v: f64) -> Self {
        Self([v; N])
    }
    #[inline(always)]
    pub fn map(self, f: impl Fn(f64) -> f64) -> Self {
        let mut o = self.0;
        for v in o.iter_mut() {
            *v = f(*v);
        }
        Self(o)
    }
    #[inline(always)]
    pub fn zip(self, r: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        let mut o = self.0;
        for (a, b) in o.iter_mut().zip(r.0.iter()) {
            *a = f(*a, *b);
        }
        Self(o)
    }
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    pub fn abs(self) -> Self {
        self.map(f64::abs)
    }
    /// 1.0 where self > r, else 0.0.
    #[inline(always)]
    pub fn gt01(self, r: Self) -> Self {
        self.zip(r, |a, b| if a > b { 1.0 } else { 0.0 })
    }
    /// `f64::min` lane by lane.
    #[inline(always)]
    pub fn min(self, r: Self) -> Self {
        self.zip(r, f64::min)
    }
    /// `f64::max` lane by lane.
    #[inline(always)]
    pub fn max(self, r: Self) -> Self {
        self.zip(r, f64::max)
    }
    /// `f64::clamp` lane by lane.
    #[inline(always)]
    pub fn clamp(self, lo: Self, hi: Self) -> Self {
        let mut o = self.0;
        for ((v, l), h) in o.iter_mut().zip(lo.0).zip(hi.0) {
            *v = v.clamp(l, h);
        }
        Self(o)
    }
    /// `if c > d { self } else { other }`, lane by lane.
    #[inline(always)]
    pub fn if_gt(self, c: Self, d: Self, other: Self) -> Self {
        let mut o = self.0;
        for (((v, c), d), e) in o.iter_mut().zip(c.0).zip(d.0).zip(other.0) {
            *v = if c > d { *v } else { e };
        }
        Self(o)
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<const N: usize> $tr for L<N> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, r: Self) -> Self {
                self.zip(r, |a, b| a $op b)
            }
        }
        impl<const N: usize> $tr<f64> for L<N> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, r: f64) -> Self {
                self.map(|a| a $op r)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl<const N: usize> Neg for L<N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}

/// The rotation matrix of a unit quaternion, in nalgebra's `to_rotation_matrix` order.
#[inline(always)]
pub fn unit_rotation<const N: usize>(w: L<N>, i: L<N>, j: L<N>, k: L<N>) -> [[L<N>; 3]; 3] {
    let (ww, ii, jj, kk) = (w * w, i * i, j * j, k * k);
    let ij = i * j * 2.0;
    let wk = w * k * 2.0;
    let wj = w * j * 2.0;
    let ik = i * k * 2.0;
    let jk = j * k * 2.0;
    let wi = w * i * 2.0;
    [
        [ww + ii - jj - kk, ij - wk, wj + ik],
        [wk + ij, ww - ii + jj - kk, jk - wi],
        [ik - wj, wi + jk, ww - ii - jj + kk],
    ]
}
