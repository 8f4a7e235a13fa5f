//! Planar geometry helpers for the scene (f64, nalgebra).

use nalgebra::Point2;

/// Whether `p` lies strictly inside the simple polygon `poly` (even–odd rule).
pub fn point_in_polygon(p: &Point2<f64>, poly: &[Point2<f64>]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
    }
    inside
}

fn orient(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    (b - a).perp(&(c - a))
}

/// Whether segments `ab` and `cd` cross properly.
pub fn segments_cross(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>, d: &Point2<f64>) -> bool {
    orient(a, b, c) * orient(a, b, d) < 0.0 && orient(c, d, a) * orient(c, d, b) < 0.0
}

/// Whether the segment `ab` enters the polygon (crosses an edge or has an endpoint inside).
pub fn segment_hits_polygon(a: &Point2<f64>, b: &Point2<f64>, poly: &[Point2<f64>]) -> bool {
    let n = poly.len();
    point_in_polygon(a, poly)
        || point_in_polygon(b, poly)
        || (0..n).any(|i| segments_cross(a, b, &poly[i], &poly[(i + 1) % n]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_outside_and_crossing() {
        let sq = [
            Point2::new(0.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(2.0, 2.0),
            Point2::new(0.0, 2.0),
        ];
        assert!(point_in_polygon(&Point2::new(1.0, 1.0), &sq));
        assert!(!point_in_polygon(&Point2::new(3.0, 1.0), &sq));
        assert!(segment_hits_polygon(
            &Point2::new(-1.0, 1.0),
            &Point2::new(3.0, 1.0),
            &sq
        ));
        assert!(!segment_hits_polygon(
            &Point2::new(-1.0, 3.0),
            &Point2::new(3.0, 3.0),
            &sq
        ));
    }
}
