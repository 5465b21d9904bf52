//! k-nearest-neighbour queries over f32 3D points (metres): a balanced kd-tree built into
//! buffers that are reused from frame to frame, queried with a fixed-size result (k <= [`MAX_K`])
//! so that a query allocates nothing, and queried for every point of a set in parallel.

use glam::Vec3;
use rayon::prelude::*;

/// Most neighbours one query returns.
pub const MAX_K: usize = 16;

/// Points per leaf: small enough to prune well, large enough to keep the tree shallow.
const LEAF: usize = 8;

#[derive(Clone, Copy, Debug)]
struct Entry {
    p: Vec3,
    /// Index of the point in the slice the tree was built from.
    index: u32,
}

#[derive(Clone, Copy, Debug)]
enum Node {
    /// Entries `start..end`.
    Leaf { start: u32, end: u32 },
    /// Points with `p[axis] <= split` on the left (the next node), the rest from `right` on.
    Inner { axis: u8, split: f32, right: u32 },
}

/// The nearest neighbours of one query, nearest first.
#[derive(Clone, Copy, Debug)]
pub struct Neighbours {
    len: usize,
    k: usize,
    dist2: [f32; MAX_K],
    index: [u32; MAX_K],
}

impl Default for Neighbours {
    fn default() -> Self {
        Self {
            len: 0,
            k: 0,
            dist2: [f32::INFINITY; MAX_K],
            index: [u32::MAX; MAX_K],
        }
    }
}

impl Neighbours {
    /// Number found (fewer than asked when the set is small).
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when none was found.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Indices into the point set the tree was built from, nearest first.
    pub fn indices(&self) -> &[u32] {
        &self.index[..self.len]
    }

    /// Squared distances, m^2, nearest first.
    pub fn dist2(&self) -> &[f32] {
        &self.dist2[..self.len]
    }

    fn reset(&mut self, k: usize) {
        self.len = 0;
        self.k = k.min(MAX_K);
    }

    #[inline]
    fn worst(&self) -> f32 {
        if self.len < self.k {
            f32::INFINITY
        } else {
            self.dist2[self.k - 1]
        }
    }

    /// Insertion into the sorted prefix: k <= 16, so this beats a heap.
    #[inline]
    fn offer(&mut self, d2: f32, index: u32) {
        if self.k == 0 || d2 >= self.worst() {
            return;
        }
        let mut i = self.len.min(self.k - 1);
        while i > 0 && self.dist2[i - 1] > d2 {
            self.dist2[i] = self.dist2[i - 1];
            self.index[i] = self.index[i - 1];
            i -= 1;
        }
        self.dist2[i] = d2;
        self.index[i] = index;
        self.len = (self.len + 1).min(self.k);
    }
}

/// A kd-tree over 3D points; build it again for each new point set (its buffers are reused).
#[derive(Clone, Debug, Default)]
pub struct KdTree {
    entries: Vec<Entry>,
    nodes: Vec<Node>,
}

impl KdTree {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of points held (non-finite input points are left out).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when the tree holds no point.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Build over `points` (metres), replacing what the tree held. Non-finite points are left
    /// out: no query ever returns them.
    pub fn build(&mut self, points: &[Vec3]) {
        self.entries.clear();
        self.entries.extend(
            points
                .iter()
                .enumerate()
                .filter(|(_, p)| p.is_finite())
                .map(|(i, &p)| Entry { p, index: i as u32 }),
        );
        self.nodes.clear();
        if !self.entries.is_empty() {
            let n = self.entries.len();
            build_node(&mut self.entries, 0, n, &mut self.nodes);
        }
    }

    /// The `k` (at most [`MAX_K`]) points nearest to `q`, leaving out the point of index
    /// `exclude` (pass the query's own index to leave it out of its own neighbours).
    pub fn nearest(&self, q: Vec3, k: usize, exclude: Option<u32>, out: &mut Neighbours) {
        out.reset(k);
        if self.nodes.is_empty() || out.k == 0 || !q.is_finite() {
            return;
        }
        self.search(0, q, exclude.unwrap_or(u32::MAX), out);
    }

    fn search(&self, node: usize, q: Vec3, exclude: u32, out: &mut Neighbours) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                for e in &self.entries[start as usize..end as usize] {
                    if e.index != exclude {
                        out.offer(e.p.distance_squared(q), e.index);
                    }
                }
            }
            Node::Inner { axis, split, right } => {
                let d = q[axis as usize] - split;
                let (near, far) = if d <= 0.0 {
                    (node + 1, right as usize)
                } else {
                    (right as usize, node + 1)
                };
                self.search(near, q, exclude, out);
                if d * d < out.worst() {
                    self.search(far, q, exclude, out);
                }
            }
        }
    }

    /// For every point of `points` (the set the tree was built from), its `k` nearest other
    /// points, in parallel. Row `i` of `indices` / `dist2` (stride `k`) holds point `i`'s,
    /// nearest first, padded with `u32::MAX` / infinity where fewer exist. `k` is capped at
    /// [`MAX_K`].
    pub fn nearest_all(
        &self,
        points: &[Vec3],
        k: usize,
        indices: &mut Vec<u32>,
        dist2: &mut Vec<f32>,
    ) {
        let k = k.min(MAX_K);
        indices.clear();
        indices.resize(points.len() * k, u32::MAX);
        dist2.clear();
        dist2.resize(points.len() * k, f32::INFINITY);
        if k == 0 {
            return;
        }
        indices
            .par_chunks_mut(k)
            .zip(dist2.par_chunks_mut(k))
            .enumerate()
            .for_each_init(Neighbours::default, |nb, (i, (idx, d2))| {
                self.nearest(points[i], k, Some(i as u32), nb);
                idx[..nb.len()].copy_from_slice(nb.indices());
                d2[..nb.len()].copy_from_slice(nb.dist2());
            });
    }
}

/// Build the subtree over `entries[lo..hi]` in preorder; returns its node index.
fn build_node(entries: &mut [Entry], lo: usize, hi: usize, nodes: &mut Vec<Node>) -> usize {
    let id = nodes.len();
    let leaf = Node::Leaf {
        start: lo as u32,
        end: hi as u32,
    };
    nodes.push(leaf);
    if hi - lo <= LEAF {
        return id;
    }
    let (mut min, mut max) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
    for e in &entries[lo..hi] {
        min = min.min(e.p);
        max = max.max(e.p);
    }
    let extent = max - min;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    if extent[axis] <= 0.0 {
        // All points equal: nothing to split on; one (large) leaf is still correct.
        return id;
    }
    let mid = (lo + hi) / 2;
    entries[lo..hi].select_nth_unstable_by(mid - lo, |a, b| a.p[axis].total_cmp(&b.p[axis]));
    let split = entries[mid].p[axis];
    build_node(entries, lo, mid, nodes);
    let right = build_node(entries, mid, hi, nodes);
    nodes[id] = Node::Inner {
        axis: axis as u8,
        split,
        right: right as u32,
    };
    id
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    fn brute(points: &[Vec3], q: Vec3, k: usize, exclude: usize) -> Vec<f32> {
        let mut d: Vec<f32> = points
            .iter()
            .enumerate()
            .filter(|(i, p)| *i != exclude && p.is_finite())
            .map(|(_, p)| p.distance_squared(q))
            .collect();
        d.sort_by(f32::total_cmp);
        d.truncate(k);
        d
    }

    #[test]
    fn matches_brute_force_on_random_and_clustered_points() {
        let mut rng = Rng::new(7);
        let mut pts: Vec<Vec3> = (0..3000)
            .map(|_| {
                Vec3::new(
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    0.01 * rng.uniform() as f32,
                )
            })
            .collect();
        // Duplicates and a non-finite point must not confuse the tree.
        pts.extend([Vec3::splat(0.5); 20]);
        pts.push(Vec3::NAN);
        let mut tree = KdTree::new();
        tree.build(&pts);
        assert_eq!(tree.len(), pts.len() - 1);
        let (mut idx, mut d2) = (Vec::new(), Vec::new());
        tree.nearest_all(&pts, 10, &mut idx, &mut d2);
        for i in (0..pts.len() - 1).step_by(37).chain(3000..3020) {
            let want = brute(&pts, pts[i], 10, i);
            assert_eq!(&d2[i * 10..i * 10 + 10], &want[..], "point {i}");
            for &j in &idx[i * 10..i * 10 + 10] {
                assert_ne!(j as usize, i);
            }
        }
        // The non-finite point gets no neighbours.
        let last = pts.len() - 1;
        assert!(idx[last * 10..].iter().all(|&j| j == u32::MAX));
    }

    #[test]
    fn small_sets_pad_and_empty_sets_return_nothing() {
        let mut tree = KdTree::new();
        let mut nb = Neighbours::default();
        tree.build(&[]);
        tree.nearest(Vec3::ZERO, 5, None, &mut nb);
        assert!(nb.is_empty());
        tree.build(&[Vec3::ZERO, Vec3::X]);
        tree.nearest(Vec3::ZERO, 5, None, &mut nb);
        assert_eq!(nb.indices(), &[0, 1]);
        tree.nearest(Vec3::ZERO, 5, Some(0), &mut nb);
        assert_eq!(nb.indices(), &[1]);
        tree.nearest(Vec3::ZERO, 40, None, &mut nb);
        assert_eq!(nb.len(), 2);
        let (mut idx, mut d2) = (Vec::new(), Vec::new());
        tree.nearest_all(&[Vec3::ZERO, Vec3::X], 3, &mut idx, &mut d2);
        assert_eq!(idx, vec![1, u32::MAX, u32::MAX, 0, u32::MAX, u32::MAX]);
        assert_eq!(d2[0], 1.0);
    }
}
