//! A reference path sampled densely: position, heading and curvature against
//! arc length, with projection of a pose onto it (the Frenet errors the MPC uses).

use std::f64::consts::PI;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub s: f64,
    pub x: f64,
    pub y: f64,
    pub psi: f64,
    pub kappa: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub s: f64,
    /// Signed lateral offset, m, positive to the left of the path.
    pub e_y: f64,
    /// Heading error, rad, wrapped to (−π, π].
    pub e_psi: f64,
    pub kappa: f64,
    pub index: usize,
}

#[derive(Debug, Clone)]
pub struct Path {
    points: Vec<PathPoint>,
}

pub(crate) fn wrap_angle(a: f64) -> f64 {
    let mut a = (a + PI) % (2.0 * PI);
    if a < 0.0 {
        a += 2.0 * PI;
    }
    a - PI
}

impl Path {
    /// Builds a path through the given points (at least two, distinct),
    /// deriving arc length, heading and curvature numerically.
    pub(crate) fn from_points(xy: &[(f64, f64)]) -> Path {
        let n = xy.len();
        let mut points: Vec<PathPoint> = Vec::with_capacity(n);
        let mut s = 0.0;
        for i in 0..n {
            if i > 0 {
                s += ((xy[i].0 - xy[i - 1].0).powi(2) + (xy[i].1 - xy[i - 1].1).powi(2)).sqrt();
            }
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let psi = (xy[b].1 - xy[a].1).atan2(xy[b].0 - xy[a].0);
            points.push(PathPoint {
                s,
                x: xy[i].0,
                y: xy[i].1,
                psi,
                kappa: 0.0,
            });
        }
        for i in 0..n {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let ds = points[b].s - points[a].s;
            if ds > 0.0 {
                points[i].kappa = wrap_angle(points[b].psi - points[a].psi) / ds;
            }
        }
        Path { points }
    }

    pub fn points(&self) -> &[PathPoint] {
        &self.points
    }

    pub fn length(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.s)
    }

    fn index_at(&self, s: f64) -> usize {
        let i = self.points.partition_point(|p| p.s <= s);
        i.saturating_sub(1).min(self.points.len().saturating_sub(2))
    }

    /// The point at arc length `s`, linearly interpolated; beyond the ends the
    /// path continues straight.
    pub fn at(&self, s: f64) -> PathPoint {
        let i = self.index_at(s);
        let (p, q) = (self.points[i], self.points[i + 1]);
        let ds = q.s - p.s;
        let t = if ds > 0.0 { (s - p.s) / ds } else { 0.0 };
        if !(0.0..=1.0).contains(&t) {
            let end = if t < 0.0 { p } else { q };
            let d = s - end.s;
            return PathPoint {
                s,
                x: end.x + d * end.psi.cos(),
                y: end.y + d * end.psi.sin(),
                psi: end.psi,
                kappa: 0.0,
            };
        }
        PathPoint {
            s,
            x: p.x + t * (q.x - p.x),
            y: p.y + t * (q.y - p.y),
            psi: p.psi + t * wrap_angle(q.psi - p.psi),
            kappa: p.kappa + t * (q.kappa - p.kappa),
        }
    }

    /// Projects a pose onto the path, searching around `hint` (the index of the
    /// last projection) so the cost stays constant along long paths.
    pub fn project(&self, x: f64, y: f64, psi: f64, hint: usize) -> Projection {
        let n = self.points.len();
        let lo = hint.saturating_sub(200);
        let hi = (hint + 200).min(n - 1);
        let mut best = lo;
        let mut best_d = f64::INFINITY;
        for i in lo..=hi {
            let p = &self.points[i];
            let d = (p.x - x).powi(2) + (p.y - y).powi(2);
            if d < best_d {
                best_d = d;
                best = i;
            }
        }
        let i = best.min(n - 2);
        let p = self.points[i];
        let q = self.points[i + 1];
        let (tx, ty) = (q.x - p.x, q.y - p.y);
        let len = (tx * tx + ty * ty).sqrt().max(1e-12);
        let (tx, ty) = (tx / len, ty / len);
        let (dx, dy) = (x - p.x, y - p.y);
        let along = dx * tx + dy * ty;
        let e_y = tx * dy - ty * dx;
        let s = p.s + along;
        let on = self.at(s);
        Projection {
            s,
            e_y,
            e_psi: wrap_angle(psi - on.psi),
            kappa: on.kappa,
            index: best,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_has_constant_curvature_and_signed_offsets() {
        let r = 23.89;
        let pts: Vec<(f64, f64)> = (0..=400)
            .map(|i| {
                let a = i as f64 / 400.0 * PI / 2.0;
                (r * a.sin(), r * (1.0 - a.cos()))
            })
            .collect();
        let path = Path::from_points(&pts);
        assert!((path.length() - r * PI / 2.0).abs() < 1e-3);
        let mid = path.at(path.length() / 2.0);
        assert!((mid.kappa - 1.0 / r).abs() < 1e-3);
        // A point 1 m towards the centre is to the left of a left-turning path.
        let (nx, ny) = (-mid.psi.sin(), mid.psi.cos());
        let proj = path.project(mid.x + nx, mid.y + ny, mid.psi + 0.1, 200);
        assert!((proj.e_y - 1.0).abs() < 1e-3, "{}", proj.e_y);
        assert!((proj.e_psi - 0.1).abs() < 1e-3);
    }

    #[test]
    fn wraps_angles() {
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
    }
}
