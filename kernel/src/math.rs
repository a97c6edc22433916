//! Small fixed-size vector and quaternion types for the contact model.

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct V3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl V3 {
    pub const ZERO: V3 = V3 { x: 0.0, y: 0.0, z: 0.0 };
    #[inline(always)]
    pub const fn new(x: f64, y: f64, z: f64) -> V3 {
        V3 { x, y, z }
    }
    #[inline(always)]
    pub fn from_array(a: [f64; 3]) -> V3 {
        V3::new(a[0], a[1], a[2])
    }
    #[inline(always)]
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
    #[inline(always)]
    pub fn dot(self, o: V3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    pub fn cross(self, o: V3) -> V3 {
        V3::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    #[inline(always)]
    pub fn norm2(self) -> f64 {
        self.dot(self)
    }
    #[inline(always)]
    pub fn norm(self) -> f64 {
        self.norm2().sqrt()
    }
    #[inline(always)]
    pub fn normalized(self) -> V3 {
        self / self.norm()
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline(always)]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline(always)]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline(always)]
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}
impl Mul<f64> for V3 {
    type Output = V3;
    #[inline(always)]
    fn mul(self, s: f64) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}
impl Mul<V3> for f64 {
    type Output = V3;
    #[inline(always)]
    fn mul(self, v: V3) -> V3 {
        v * self
    }
}
impl Div<f64> for V3 {
    type Output = V3;
    #[inline(always)]
    fn div(self, s: f64) -> V3 {
        V3::new(self.x / s, self.y / s, self.z / s)
    }
}
impl AddAssign for V3 {
    #[inline(always)]
    fn add_assign(&mut self, o: V3) {
        *self = *self + o;
    }
}
impl SubAssign for V3 {
    #[inline(always)]
    fn sub_assign(&mut self, o: V3) {
        *self = *self - o;
    }
}

/// Unit quaternion (w, x, y, z) giving a body's orientation: world = q body q*.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Quat {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Default for Quat {
    fn default() -> Self {
        Quat::IDENTITY
    }
}

impl Quat {
    pub const IDENTITY: Quat = Quat { w: 1.0, x: 0.0, y: 0.0, z: 0.0 };

    pub fn from_array(a: [f64; 4]) -> Quat {
        Quat { w: a[0], x: a[1], y: a[2], z: a[3] }
    }
    pub fn to_array(self) -> [f64; 4] {
        [self.w, self.x, self.y, self.z]
    }

    /// Hamilton product self ⊗ o: the rotation o followed by self.
    #[inline(always)]
    pub fn then_after(self, o: Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }

    #[inline(always)]
    pub fn normalized(self) -> Quat {
        let n = (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt();
        Quat { w: self.w / n, x: self.x / n, y: self.y / n, z: self.z / n }
    }

    pub fn norm(self) -> f64 {
        (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }

    /// exp(θ/2) for a rotation vector θ (angle |θ| about θ/|θ|).
    #[inline(always)]
    pub fn from_rotation_vector(theta: V3) -> Quat {
        let angle = theta.norm();
        let half = 0.5 * angle;
        // sin(h)/angle = ½ sinc(h); its series avoids 0/0 for tiny rotations.
        let (c, s_over_angle) = if angle < 1e-5 {
            let h2 = half * half;
            (1.0 - h2 * 0.5 + h2 * h2 / 24.0, 0.5 * (1.0 - h2 / 6.0 + h2 * h2 / 120.0))
        } else {
            (libm::cos(half), libm::sin(half) / angle)
        };
        Quat { w: c, x: theta.x * s_over_angle, y: theta.y * s_over_angle, z: theta.z * s_over_angle }
    }

    /// Rotate a body-frame vector into the world frame: q v q*.
    #[inline(always)]
    pub fn rotate(self, v: V3) -> V3 {
        let u = V3::new(self.x, self.y, self.z);
        let t = u.cross(v) * 2.0;
        v + t * self.w + u.cross(t)
    }

    /// Rotate a world-frame vector into the body frame: q* v q.
    #[inline(always)]
    pub fn rotate_inverse(self, v: V3) -> V3 {
        Quat { w: self.w, x: -self.x, y: -self.y, z: -self.z }.rotate(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_roundtrip_and_axis() {
        let q = Quat::from_rotation_vector(V3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let v = q.rotate(V3::new(1.0, 0.0, 0.0));
        assert!((v - V3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
        let back = q.rotate_inverse(v);
        assert!((back - V3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        // small-angle branch agrees with the exact one at the switch
        let a = Quat::from_rotation_vector(V3::new(0.999e-5, 0.0, 0.0));
        let b = Quat::from_rotation_vector(V3::new(1.001e-5, 0.0, 0.0));
        let exact = |t: f64| (t / 2.0).sin();
        assert!((a.x - exact(0.999e-5)).abs() < 1e-21 && (b.x - exact(1.001e-5)).abs() < 1e-21);
        assert!((a.w - (0.999e-5f64 / 2.0).cos()).abs() < 1e-16);
    }
}
