//! Ray casting against yaw-oriented boxes with a bounding-volume hierarchy.
//!
//! Frame: the scene frame (x right, y down, z forward, metres; the ground is `y = GROUND_Y_M`).
//! Ray directions are not normalised: a camera ray has `z = 1` in its camera frame, so the hit
//! parameter is the camera-z depth.

use nalgebra::Vector3;

/// A ray `origin + t * dir`, `t > 0`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ray {
    pub origin: Vector3<f64>,
    pub dir: Vector3<f64>,
}

/// A box rotated by `yaw` about the vertical (y) axis: local x = right, z = along the road.
#[derive(Debug, Clone, Copy)]
pub(crate) struct YawBox {
    pub centre: Vector3<f64>,
    pub half: Vector3<f64>,
    pub cos_yaw: f64,
    pub sin_yaw: f64,
}

/// Where a ray met a box, in the box's local frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BoxHit {
    pub t: f64,
    /// Hit point relative to the box centre, box-local axes.
    pub local: Vector3<f64>,
    /// Face axis (0 = ±x, 1 = ±y, 2 = ±z) and its sign.
    pub axis: usize,
    pub sign: f64,
}

impl YawBox {
    /// A box with centre, half extents and yaw (radians, rotation about +y).
    pub fn new(centre: Vector3<f64>, half: Vector3<f64>, yaw: f64) -> Self {
        Self {
            centre,
            half,
            cos_yaw: yaw.cos(),
            sin_yaw: yaw.sin(),
        }
    }

    /// Scene → local rotation (transpose of Ry(yaw)).
    #[inline]
    pub fn rotate_to_local(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let (c, s) = (self.cos_yaw, self.sin_yaw);
        Vector3::new(c * v.x - s * v.z, v.y, s * v.x + c * v.z)
    }

    /// Local → scene rotation (Ry(yaw)).
    #[inline]
    pub fn rotate_to_scene(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let (c, s) = (self.cos_yaw, self.sin_yaw);
        Vector3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)
    }

    /// The scene-frame axis-aligned bounds.
    pub fn aabb(&self) -> Aabb {
        let (c, s) = (self.cos_yaw.abs(), self.sin_yaw.abs());
        let ex = c * self.half.x + s * self.half.z;
        let ez = s * self.half.x + c * self.half.z;
        let e = Vector3::new(ex, self.half.y, ez);
        Aabb {
            min: self.centre - e,
            max: self.centre + e,
        }
    }

    /// The nearest entry of the ray into the box with `t_min < t < t_max` (slab test).
    #[inline]
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<BoxHit> {
        let o = self.rotate_to_local(&(ray.origin - self.centre));
        let d = self.rotate_to_local(&ray.dir);
        let mut t0 = t_min;
        let mut t1 = t_max;
        let mut axis = usize::MAX;
        let mut sign = 0.0;
        for a in 0..3 {
            if d[a] == 0.0 {
                if o[a].abs() > self.half[a] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[a];
            let mut near = (-self.half[a] - o[a]) * inv;
            let mut far = (self.half[a] - o[a]) * inv;
            // The face entered is the one facing the ray: -half when d > 0.
            let mut s = -1.0;
            if near > far {
                std::mem::swap(&mut near, &mut far);
                s = 1.0;
            }
            if near > t0 {
                t0 = near;
                axis = a;
                sign = s;
            }
            t1 = t1.min(far);
            if t0 > t1 {
                return None;
            }
        }
        // A ray starting inside the box (axis never set) is not a surface hit.
        (axis != usize::MAX).then(|| BoxHit {
            t: t0,
            local: o + d * t0,
            axis,
            sign,
        })
    }
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&o.min),
            max: self.max.sup(&o.max),
        }
    }

    /// Whether the ray (given its reciprocal direction) crosses the box within (t_min, t_max).
    #[inline]
    fn hit(&self, origin: &Vector3<f64>, inv_dir: &Vector3<f64>, t_min: f64, t_max: f64) -> bool {
        let mut t0 = t_min;
        let mut t1 = t_max;
        for a in 0..3 {
            let mut near = (self.min[a] - origin[a]) * inv_dir[a];
            let mut far = (self.max[a] - origin[a]) * inv_dir[a];
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            // NaN (0 * inf on a slab boundary) compares false and leaves the interval unchanged.
            if near > t0 {
                t0 = near;
            }
            if far < t1 {
                t1 = far;
            }
            if t0 > t1 {
                return false;
            }
        }
        true
    }
}

#[derive(Debug, Clone, Copy)]
enum NodeKind {
    Leaf { start: usize, count: usize },
    Inner { left: usize, right: usize },
}

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    kind: NodeKind,
}

/// A bounding-volume hierarchy over boxes (median split on the widest centroid axis).
#[derive(Debug, Clone)]
pub(crate) struct Bvh {
    nodes: Vec<Node>,
    /// Box indices in leaf order.
    order: Vec<usize>,
}

const LEAF_SIZE: usize = 4;

impl Bvh {
    /// Builds the hierarchy over `boxes` (the indices returned by [`Bvh::closest`] index it).
    pub fn build(boxes: &[YawBox]) -> Self {
        let bounds: Vec<Aabb> = boxes.iter().map(YawBox::aabb).collect();
        let mut order: Vec<usize> = (0..boxes.len()).collect();
        let mut nodes = Vec::with_capacity(2 * boxes.len().max(1));
        if !boxes.is_empty() {
            Self::build_node(&bounds, &mut order, 0, boxes.len(), &mut nodes);
        }
        Self { nodes, order }
    }

    fn build_node(
        bounds: &[Aabb],
        order: &mut [usize],
        start: usize,
        end: usize,
        nodes: &mut Vec<Node>,
    ) -> usize {
        let slice = &mut order[start..end];
        let total = slice[1..]
            .iter()
            .fold(bounds[slice[0]], |acc, &i| acc.union(&bounds[i]));
        let id = nodes.len();
        nodes.push(Node {
            bounds: total,
            kind: NodeKind::Leaf {
                start,
                count: end - start,
            },
        });
        if end - start <= LEAF_SIZE {
            return id;
        }
        let centre = |i: usize| (bounds[i].min + bounds[i].max) * 0.5;
        let (mut lo, mut hi) = (centre(slice[0]), centre(slice[0]));
        for &i in slice.iter() {
            lo = lo.inf(&centre(i));
            hi = hi.sup(&centre(i));
        }
        let ext = hi - lo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = slice.len() / 2;
        slice.select_nth_unstable_by(mid, |&a, &b| centre(a)[axis].total_cmp(&centre(b)[axis]));
        let left = Self::build_node(bounds, order, start, start + mid, nodes);
        let right = Self::build_node(bounds, order, start + mid, end, nodes);
        nodes[id].kind = NodeKind::Inner { left, right };
        id
    }

    /// The closest box hit with `t_min < t < t_max`: (box index, hit).
    pub fn closest(
        &self,
        boxes: &[YawBox],
        ray: &Ray,
        t_min: f64,
        mut t_max: f64,
    ) -> Option<(usize, BoxHit)> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = Vector3::new(1.0 / ray.dir.x, 1.0 / ray.dir.y, 1.0 / ray.dir.z);
        let mut best = None;
        let mut stack = [0usize; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top]];
            if !node.bounds.hit(&ray.origin, &inv, t_min, t_max) {
                continue;
            }
            match node.kind {
                NodeKind::Leaf { start, count } => {
                    for &i in &self.order[start..start + count] {
                        if let Some(h) = boxes[i].intersect(ray, t_min, t_max) {
                            t_max = h.t;
                            best = Some((i, h));
                        }
                    }
                }
                NodeKind::Inner { left, right } => {
                    stack[top] = left;
                    stack[top + 1] = right;
                    top += 2;
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn box_hit_is_on_the_surface_and_faces_the_ray() {
        let b = YawBox::new(
            Vector3::new(1.0, 0.5, 10.0),
            Vector3::new(1.0, 0.5, 2.0),
            0.3,
        );
        let ray = Ray {
            origin: Vector3::zeros(),
            dir: Vector3::new(0.1, 0.05, 1.0),
        };
        let h = b.intersect(&ray, 1e-9, f64::INFINITY).unwrap();
        // The hit point lies on the face it reports.
        assert!((h.local[h.axis].abs() - b.half[h.axis]).abs() < 1e-9);
        assert_eq!(h.local[h.axis].signum(), h.sign);
        // The face normal points back at the ray.
        let n = b.rotate_to_scene(&(Vector3::ith(h.axis, 1.0) * h.sign));
        assert!(n.dot(&ray.dir) < 0.0);
        // Same point from both parameterisations.
        let p = ray.origin + ray.dir * h.t;
        assert!((b.centre + b.rotate_to_scene(&h.local) - p).norm() < 1e-9);
    }

    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let boxes: Vec<YawBox> = (0..300)
            .map(|_| {
                YawBox::new(
                    Vector3::new(
                        rng.gen_range(-30.0..30.0),
                        rng.gen_range(-3.0..1.0),
                        rng.gen_range(-10.0..100.0),
                    ),
                    Vector3::new(
                        rng.gen_range(0.1..3.0),
                        rng.gen_range(0.1..2.0),
                        rng.gen_range(0.1..5.0),
                    ),
                    rng.gen_range(-0.5..0.5),
                )
            })
            .collect();
        let bvh = Bvh::build(&boxes);
        let mut hits = 0;
        for _ in 0..3000 {
            let ray = Ray {
                origin: Vector3::new(rng.gen_range(-2.0..2.0), -0.5, rng.gen_range(-5.0..5.0)),
                dir: Vector3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-0.3..0.3),
                    rng.gen_range(-1.0..1.0),
                ),
            };
            let brute = boxes
                .iter()
                .enumerate()
                .filter_map(|(i, b)| b.intersect(&ray, 1e-9, 1e9).map(|h| (i, h.t)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let fast = bvh.closest(&boxes, &ray, 1e-9, 1e9).map(|(i, h)| (i, h.t));
            assert_eq!(brute.map(|b| b.0), fast.map(|f| f.0));
            if let (Some(a), Some(b)) = (brute, fast) {
                assert_eq!(a.1, b.1);
                hits += 1;
            }
        }
        assert!(hits > 300, "{hits}");
    }
}
