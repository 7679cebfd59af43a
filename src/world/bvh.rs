//! A bounding-box hierarchy over many small world-frame primitives (the triangles of a mesh,
//! the points of a cloud), and the best-first nearest search the clearance queries run on it.
//!
//! **Layout.** The primitives are sorted along a Morton (Z-order) curve of their box centres
//! (up to 16 bits per axis over the cube around the set's bounds), cut into buckets of [`BUCKET`]
//! consecutive primitives, and the buckets are the leaves (a power of two of them, padded with
//! empty boxes) of a complete binary tree stored implicitly in pre-order: a node of a subtree of
//! `h` levels at index `i` has its children at `i + 1` and `i + 2^(h−1)`, so every subtree is
//! one contiguous block and a search that stays in one region of space stays in a few cache
//! lines. Building is a radix sort plus linear passes and a few allocations; the tree holds no
//! pointers, so a query is an index walk over flat arrays.
//!
//! **Query.** [`BoxTree::nearest`] visits the nodes whose lower bound (supplied by the caller,
//! in metres) is below the best value found so far, the nearer child first, and hands each
//! surviving bucket to the caller, who may lower the best value. Started from a finite bound
//! (the influence distance) it prunes everything farther; started from infinity it is an exact
//! nearest search. The work is that of the buckets whose boxes come within the final best value
//! of the query, plus their ancestors: logarithmic in the number of primitives for a query
//! away from a surface whose triangles are small against that distance.
//!
//! **Starting bound.** Started from the distance to a primitive that is probably nearest (the
//! nearest of the previous query of the same link), the search skips from the root down every
//! subtree that cannot beat it, instead of first descending to some leaf to find a bound.

use crate::math::{Mat3, Real, Vec3};
use crate::world::scene::WorldAabb;

/// Primitives per leaf bucket.
pub(crate) const BUCKET: usize = 4;

/// Capacity of the traversal stack; the tree is at most 32 levels deep (at most 2³² buckets),
/// and a depth-first walk holds at most one deferred sibling per level.
const STACK: usize = 64;

/// How far (metres) a lower bound may exceed the best distance so far and what it bounds still
/// be searched: by a tree node, a triangle's prefilters, or a whole obstacle pair. Bounds are
/// computed in floating point and can exceed what they bound by a few ulps; pruned on such a
/// bound, a node could hold the nearest primitive by the primitives' own arithmetic, and the
/// answer would then depend on the order of the search (on the hint). A nanometre is far above
/// those ulps and far below anything geometric.
pub(crate) const PRUNE_SLACK: Real = 1e-9;

/// The box that contains nothing: its distance to anything is infinite.
const EMPTY: WorldAabb = WorldAabb {
    mins: Vec3::new(Real::INFINITY, Real::INFINITY, Real::INFINITY),
    maxs: Vec3::new(Real::NEG_INFINITY, Real::NEG_INFINITY, Real::NEG_INFINITY),
};

/// Most bits per axis of a Morton key: 65 536 cells along each side of the set's bounds, finer
/// than any bucket of a set of up to 2³² primitives needs in practice, and a 48-bit key.
const MORTON_BITS: u32 = 16;

/// Bits per axis of the Morton keys of `count` primitives, and the bits their indices take: a
/// key and its primitive's index share one `u64` (key above index), so that the sort moves 8
/// bytes a primitive, not 16. Up to 2¹⁶ primitives the key has all [`MORTON_BITS`] per axis;
/// beyond, one bit less per three index bits (15 up to 2¹⁹, 14 up to 2²², …): cells of
/// 1/32 768 of the set's extent at 10⁵ primitives, still far finer than their spacing.
fn key_bits(count: usize) -> (u32, u32) {
    let index_bits = usize::BITS - count.saturating_sub(1).leading_zeros();
    (MORTON_BITS.min((u64::BITS - index_bits) / 3), index_bits)
}

/// Digit width of [`radix_sort`]: at most four passes over a 48-bit key, 4096 counters each.
const RADIX_BITS: u32 = 12;

/// Sorts `keys` by their bits `low .. low + bits` (at most 48), stably: a least-significant-
/// digit radix sort, passes of 12 bits, linear in the count (a comparison sort of 10⁵ keys took
/// most of a point cloud's build). Every pass's digit counts come from one read of the keys,
/// and a pass in which every key has the same digit is skipped.
fn radix_sort(keys: &mut Vec<u64>, low: u32, bits: u32) {
    const RADIX: usize = 1 << RADIX_BITS;
    debug_assert!(u32::try_from(keys.len()).is_ok(), "counts fit u32");
    debug_assert!(bits <= 48 && low + bits <= u64::BITS);
    let shift = |pass: usize| low + pass as u32 * RADIX_BITS;
    let mut count = vec![[0u32; RADIX]; bits.div_ceil(RADIX_BITS) as usize];
    for &k in keys.iter() {
        for (pass, c) in count.iter_mut().enumerate() {
            c[((k >> shift(pass)) as usize) & (RADIX - 1)] += 1;
        }
    }
    let mut other = Vec::new();
    for (pass, c) in count.iter_mut().enumerate() {
        if c.iter().any(|&n| n as usize == keys.len()) {
            // Every key has the same digit here: this pass would not move anything.
            continue;
        }
        let mut at = 0;
        for c in c.iter_mut() {
            let n = *c;
            *c = at;
            at += n;
        }
        if other.len() != keys.len() {
            other = vec![0u64; keys.len()];
        }
        // The last pass may reach above `low + bits`: those bits are zero in a Morton key.
        let shift = shift(pass);
        for &e in keys.iter() {
            let d = ((e >> shift) as usize) & (RADIX - 1);
            other[c[d] as usize] = e;
            c[d] += 1;
        }
        std::mem::swap(keys, &mut other);
    }
}

/// Appends to `boxes` (in pre-order, so that the node at index `i` lands at `boxes[i]`) the
/// subtree of `levels` levels over the leaves from `first`, where leaves from `buckets` on are
/// padding and `leaf(j)` is the box of bucket `j`; returns the subtree's box.
fn fill(
    boxes: &mut Vec<WorldAabb>,
    leaf: &impl Fn(usize) -> WorldAabb,
    levels: u32,
    first: usize,
    buckets: usize,
) -> WorldAabb {
    if first >= buckets {
        // Padding only: empty boxes all the way down.
        boxes.resize(boxes.len() + (1 << levels) - 1, EMPTY);
        return EMPTY;
    }
    if levels == 1 {
        let b = leaf(first);
        boxes.push(b);
        return b;
    }
    let i = boxes.len();
    boxes.push(EMPTY);
    let l = fill(boxes, leaf, levels - 1, first, buckets);
    let r = fill(
        boxes,
        leaf,
        levels - 1,
        first + (1 << (levels - 2)),
        buckets,
    );
    let b = WorldAabb {
        mins: l.mins.inf(&r.mins),
        maxs: l.maxs.sup(&r.maxs),
    };
    boxes[i] = b;
    b
}

/// An implicit binary tree of world boxes over primitives sorted along a Morton curve.
#[derive(Debug, Clone)]
pub(crate) struct BoxTree {
    /// Node boxes in heap order; the last `leaves` are the buckets.
    boxes: Vec<WorldAabb>,
    /// How many leaves (a power of two, ≥ 1).
    leaves: usize,
    /// How many primitives.
    count: usize,
}

/// Interleaves the low 21 bits of `x` with two zero bits between each.
#[inline]
fn spread(x: u64) -> u64 {
    let mut x = x & 0x1f_ffff;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// The order of `count` primitives along the Morton curve of their centres (`centre(i)`,
/// world frame, finite): position `k` of the sorted set is primitive `order[k]`; equal keys
/// keep their index order.
pub(crate) fn morton_order(count: usize, centre: impl Fn(usize) -> Vec3) -> Vec<u32> {
    assert!(
        count <= u32::MAX as usize,
        "primitive count exceeds u32 indices"
    );
    let mut lo = Vec3::repeat(Real::INFINITY);
    let mut hi = Vec3::repeat(Real::NEG_INFINITY);
    for i in 0..count {
        let c = centre(i);
        lo = lo.inf(&c);
        hi = hi.sup(&c);
    }
    let (axis_bits, index_bits) = key_bits(count);
    let cells = ((1u64 << axis_bits) - 1) as Real;
    // One scale for the three axes, so that the curve's cells are cubes: scaled per axis,
    // a flat set (a floor, a sheet) would have its thin axis stretched to the others'
    // length, and a bucket would gather primitives of one height from far apart.
    let extent = (hi - lo).max();
    let scale = if extent > 0.0 { cells / extent } else { 0.0 };
    let mut keys: Vec<u64> = (0..count)
        .map(|i| {
            let q = (centre(i) - lo) * scale;
            // Through i32 (cells < 2¹⁷, so the same integer): one conversion instruction, where
            // a conversion to u64 is a branchy sequence on x86-64 before AVX-512.
            let cell = |x: Real| x.clamp(0.0, cells) as i32 as u64;
            let code = spread(cell(q.x)) | (spread(cell(q.y)) << 1) | (spread(cell(q.z)) << 2);
            (code << index_bits) | i as u64
        })
        .collect();
    // The indices below the keys are in order already, and the sort is stable.
    radix_sort(&mut keys, index_bits, 3 * axis_bits);
    let index = (1u64 << index_bits) - 1;
    keys.into_iter().map(|k| (k & index) as u32).collect()
}

impl BoxTree {
    /// The tree over `count` primitives already in the curve's order ([`morton_order`]), whose
    /// world boxes `sorted_bounds(k)` gives by sorted position. Bucket `j` holds sorted
    /// positions `j * BUCKET .. min((j + 1) * BUCKET, count)`.
    pub(crate) fn over_sorted(count: usize, sorted_bounds: impl Fn(usize) -> WorldAabb) -> Self {
        let buckets = count.div_ceil(BUCKET).max(1);
        let leaves = buckets.next_power_of_two();
        let leaf = |j: usize| {
            let start = j * BUCKET;
            (start..(start + BUCKET).min(count)).fold(EMPTY, |b, k| {
                let p = sorted_bounds(k);
                WorldAabb {
                    mins: b.mins.inf(&p.mins),
                    maxs: b.maxs.sup(&p.maxs),
                }
            })
        };
        let mut boxes = Vec::with_capacity(2 * leaves - 1);
        fill(&mut boxes, &leaf, leaves.trailing_zeros() + 1, 0, buckets);
        debug_assert_eq!(boxes.len(), 2 * leaves - 1);
        BoxTree {
            boxes,
            leaves,
            count,
        }
    }

    /// The box of leaf `j`, found by descending the pre-order layout.
    #[cfg(test)]
    fn leaf_box(&self, j: usize) -> WorldAabb {
        let (mut i, mut levels, mut first) = (0usize, self.leaves.trailing_zeros() + 1, 0usize);
        while levels > 1 {
            let half = 1 << (levels - 2);
            if j < first + half {
                i += 1;
            } else {
                i += 1 << (levels - 1);
                first += half;
            }
            levels -= 1;
        }
        self.boxes[i]
    }

    /// The box around every primitive (world frame, metres).
    #[inline]
    pub(crate) fn root(&self) -> WorldAabb {
        self.boxes[0]
    }

    /// The world box of node `i` (empty for a padding leaf and a subtree of padding).
    #[inline]
    pub(crate) fn node_box(&self, i: usize) -> &WorldAabb {
        &self.boxes[i]
    }

    /// Per node, in node order, a value computed bottom-up: `leaf(range)` for a leaf with its
    /// sorted primitive range (empty for padding), `join(left, right)` above.
    pub(crate) fn fold<T: Copy>(
        &self,
        mut leaf: impl FnMut(std::ops::Range<usize>) -> T,
        mut join: impl FnMut(&T, &T) -> T,
    ) -> Vec<T> {
        fn go<T: Copy>(
            out: &mut Vec<Option<T>>,
            count: usize,
            i: usize,
            levels: u32,
            first: usize,
            leaf: &mut impl FnMut(std::ops::Range<usize>) -> T,
            join: &mut impl FnMut(&T, &T) -> T,
        ) -> T {
            let v = if levels == 1 {
                let start = (first * BUCKET).min(count);
                leaf(start..(start + BUCKET).min(count))
            } else {
                let l = go(out, count, i + 1, levels - 1, first, leaf, join);
                let r = go(
                    out,
                    count,
                    i + (1 << (levels - 1)),
                    levels - 1,
                    first + (1 << (levels - 2)),
                    leaf,
                    join,
                );
                join(&l, &r)
            };
            out[i] = Some(v);
            v
        }
        let mut out = vec![None; self.boxes.len()];
        go(
            &mut out,
            self.count,
            0,
            self.leaves.trailing_zeros() + 1,
            0,
            &mut leaf,
            &mut join,
        );
        out.into_iter()
            .map(|v| v.expect("every node is filled"))
            .collect()
    }

    /// Best-first search: starting from `best` (metres, may be infinite), visits every bucket
    /// whose node's `lower_bound` is below the current best, nearer subtrees first, and calls
    /// `bucket(range, best)` with the bucket's sorted primitive range; `bucket` returns the new
    /// best (≤ the one it was given). Returns the final best.
    ///
    /// `lower_bound(i)` is called with a node index (the order of [`BoxTree::node_box`] and
    /// [`BoxTree::fold`]) and must never exceed the value of any primitive under node `i`;
    /// then the result is the minimum of `best` and the values of all primitives. No
    /// allocation.
    #[inline]
    pub(crate) fn nearest(
        &self,
        mut best: Real,
        lower_bound: impl Fn(usize) -> Real,
        mut bucket: impl FnMut(std::ops::Range<usize>, Real) -> Real,
    ) -> Real {
        // A node is (index, levels of its subtree, first leaf under it).
        let mut stack = [(0usize, 0u32, 0usize, 0.0 as Real); STACK];
        let mut depth = 0;
        let (mut node, mut levels, mut first) = (0usize, self.leaves.trailing_zeros() + 1, 0usize);
        let mut bound = lower_bound(0);
        loop {
            if bound < best + PRUNE_SLACK {
                if levels == 1 {
                    let start = first * BUCKET;
                    if start < self.count {
                        best = bucket(start..(start + BUCKET).min(self.count), best);
                    }
                } else {
                    let (l, r) = (node + 1, node + (1 << (levels - 1)));
                    let (fl, fr) = (first, first + (1 << (levels - 2)));
                    let (bl, br) = (lower_bound(l), lower_bound(r));
                    let ((near, fn_, bn), (far, ff, bf)) = if bl <= br {
                        ((l, fl, bl), (r, fr, br))
                    } else {
                        ((r, fr, br), (l, fl, bl))
                    };
                    levels -= 1;
                    if bf < best + PRUNE_SLACK {
                        stack[depth] = (far, levels, ff, bf);
                        depth += 1;
                    }
                    (node, first, bound) = (near, fn_, bn);
                    continue;
                }
            }
            if depth == 0 {
                return best;
            }
            depth -= 1;
            (node, levels, first, bound) = stack[depth];
        }
    }
}

/// A box in its own orthonormal frame: world-frame centre, the frame's axes as the rows of
/// `axes` (so `axes · (p − centre)` are the box coordinates of `p`), and half extents along
/// them. Oriented to a patch of surface (its last axis along the patch's normal), a box is as
/// thin as the patch is curved, where a world-aligned box around a sloping patch is as thick
/// as the patch is wide times its slope.
#[derive(Debug, Clone, Copy)]
pub(crate) struct OrientedBox {
    centre: Vec3,
    axes: Mat3,
    /// Half extents, metres; negative for the empty box.
    half: Vec3,
}

impl OrientedBox {
    /// The box that contains nothing.
    pub(crate) const EMPTY: OrientedBox = OrientedBox {
        centre: Vec3::new(0.0, 0.0, 0.0),
        axes: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        half: Vec3::new(-1.0, -1.0, -1.0),
    };

    /// Whether the box contains nothing.
    #[inline]
    pub(crate) fn is_empty(&self) -> bool {
        // NaN half extents count as empty too.
        self.half.x.is_nan() || self.half.x < 0.0
    }

    /// The smallest box with last axis along `normal` (any length; world axes when it is zero
    /// or not finite) around `points` (empty when there are none). Padded by a few ulps of
    /// the coordinates, so that rounding in the frame change never leaves a point outside.
    pub(crate) fn around(normal: &Vec3, points: impl IntoIterator<Item = Vec3>) -> OrientedBox {
        let axes = frame_along(normal);
        let mut points = points.into_iter();
        let Some(origin) = points.next() else {
            return OrientedBox::EMPTY;
        };
        let (mut lo, mut hi) = (Vec3::zeros(), Vec3::zeros());
        for p in points {
            let q = axes * (p - origin);
            lo = lo.inf(&q);
            hi = hi.sup(&q);
        }
        let mid = (lo + hi) * 0.5;
        let scale = origin.amax() + (hi - lo).amax() + 1.0;
        OrientedBox {
            centre: origin + axes.tr_mul(&mid),
            axes,
            half: (hi - lo) * 0.5 + Vec3::repeat(scale * 8.0 * Real::EPSILON),
        }
    }

    /// The world box `b` as an oriented box (the world axes; empty for the empty box).
    pub(crate) fn from_aabb(b: &WorldAabb) -> OrientedBox {
        if b.mins.x.is_nan() || b.maxs.x.is_nan() || b.mins.x > b.maxs.x {
            return OrientedBox::EMPTY;
        }
        let scale = b.mins.amax().max(b.maxs.amax()) + 1.0;
        OrientedBox {
            centre: (b.mins + b.maxs) * 0.5,
            axes: Mat3::identity(),
            half: (b.maxs - b.mins) * 0.5 + Vec3::repeat(scale * 4.0 * Real::EPSILON),
        }
    }

    /// The box's volume, m³ (0 when empty).
    pub(crate) fn volume(&self) -> Real {
        if self.is_empty() {
            0.0
        } else {
            8.0 * self.half.x * self.half.y * self.half.z
        }
    }

    /// The eight corners (none when empty), world frame.
    pub(crate) fn corners(&self) -> impl Iterator<Item = Vec3> + '_ {
        let n = if self.is_empty() { 0 } else { 8 };
        (0..n).map(move |k| {
            let s = Vec3::new(
                if k & 1 == 0 { -1.0 } else { 1.0 },
                if k & 2 == 0 { -1.0 } else { 1.0 },
                if k & 4 == 0 { -1.0 } else { 1.0 },
            );
            self.centre + self.axes.tr_mul(&self.half.component_mul(&s))
        })
    }

    /// A lower bound (metres) on the distance between the segment `a`–`b` and anything in the
    /// box; infinite for the empty box.
    ///
    /// The larger of two separating bounds, both in the box's frame: the distance between the
    /// box and the segment's own box in that frame, and the gap along the unit axis from the
    /// segment's point nearest the box centre towards that centre (where the box projects to
    /// `c·u ± Σ h_k |u_k|`). The second is tight to second order in the box's width for a thin
    /// box beside a long segment.
    #[inline]
    pub(crate) fn lower_bound(&self, a: &Vec3, b: &Vec3) -> Real {
        if self.is_empty() {
            return Real::INFINITY;
        }
        let pa = self.axes * (a - self.centre);
        let pb = self.axes * (b - self.centre);
        let h = &self.half;
        let mut gap2 = 0.0;
        for k in 0..3 {
            let g = (pa[k].min(pb[k]) - h[k]).max(-h[k] - pa[k].max(pb[k]));
            if g > 0.0 {
                gap2 += g * g;
            }
        }
        let gap = gap2.sqrt();
        let d = pb - pa;
        let dd = d.norm_squared();
        let t = if dd > 0.0 {
            (-pa.dot(&d) / dd).clamp(0.0, 1.0)
        } else {
            0.0
        };
        // The segment's point nearest the centre, relative to it; the axis is −w / |w|.
        let w = pa + d * t;
        let len = w.norm();
        if len.is_nan() || len <= 0.0 {
            return gap;
        }
        let spread = h.x * w.x.abs() + h.y * w.y.abs() + h.z * w.z.abs();
        gap.max((pa.dot(&w).min(pb.dot(&w)) - spread) / len)
    }
}

/// An orthonormal frame (rows) whose last axis is along `n`; the world axes when `n` has no
/// direction.
fn frame_along(n: &Vec3) -> Mat3 {
    let len = n.norm();
    if !(len.is_finite() && len > 0.0) {
        return Mat3::identity();
    }
    let z = n / len;
    // Start from the world axis least aligned with the normal.
    let helper = if z.x.abs() <= z.y.abs() && z.x.abs() <= z.z.abs() {
        Vec3::x()
    } else if z.y.abs() <= z.z.abs() {
        Vec3::y()
    } else {
        Vec3::z()
    };
    let x = helper.cross(&z).normalize();
    let y = z.cross(&x);
    Mat3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A lower bound (metres) on the distance between the segment `a`–`b` (whose own box is
/// `seg_box`) and anything inside `node`; infinite for the empty box.
///
/// The larger of two separating-axis gaps (the distance between two sets is at least the gap
/// between their projections on any unit axis): the box–box gap (the three coordinate axes),
/// and the gap along the unit axis `u` from the segment's point nearest the box centre towards
/// that centre, where the box projects to `c·u ± Σ h_k |u_k|`. The second is tight for a thin
/// box (a bucket of a flat patch of mesh) under a long segment, where the box–box gap is not.
#[inline]
pub(crate) fn segment_box_lower_bound(
    a: &Vec3,
    b: &Vec3,
    seg_box: &WorldAabb,
    node: &WorldAabb,
) -> Real {
    if node.mins.x > node.maxs.x {
        return Real::INFINITY;
    }
    let gap = seg_box.distance(node);
    let c = (node.mins + node.maxs) * 0.5;
    let h = (node.maxs - node.mins) * 0.5;
    let d = b - a;
    let dd = d.norm_squared();
    let t = if dd > 0.0 {
        ((c - a).dot(&d) / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let v = c - (a + d * t);
    let len = v.norm();
    if len.is_nan() || len <= 0.0 {
        return gap;
    }
    let u = v / len;
    let box_low = c.dot(&u) - (h.x * u.x.abs() + h.y * u.y.abs() + h.z * u.z.abs());
    let seg_high = a.dot(&u).max(b.dot(&u));
    gap.max(box_low - seg_high)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point_box(p: Vec3) -> WorldAabb {
        WorldAabb { mins: p, maxs: p }
    }

    /// The order and tree over primitives with boxes `bounds(i)`, the way the library builds
    /// them.
    fn build(count: usize, bounds: impl Fn(usize) -> WorldAabb) -> (BoxTree, Vec<u32>) {
        let order = morton_order(count, |i| {
            let b = bounds(i);
            (b.mins + b.maxs) * 0.5
        });
        let tree = BoxTree::over_sorted(count, |k| bounds(order[k] as usize));
        (tree, order)
    }

    /// The same build written the plain way (the first version of this module): Morton keys
    /// sorted by the standard library's stable sort, every leaf's box into an array of its own,
    /// then the pre-order boxes filled recursively over that array.
    fn reference_build(
        count: usize,
        bounds: impl Fn(usize) -> WorldAabb,
    ) -> (Vec<WorldAabb>, Vec<u32>) {
        let centre = |b: &WorldAabb| (b.mins + b.maxs) * 0.5;
        let (mut lo, mut hi) = (
            Vec3::repeat(Real::INFINITY),
            Vec3::repeat(Real::NEG_INFINITY),
        );
        for i in 0..count {
            lo = lo.inf(&centre(&bounds(i)));
            hi = hi.sup(&centre(&bounds(i)));
        }
        let cells = ((1u64 << key_bits(count).0) - 1) as Real;
        let extent = (hi - lo).max();
        let scale = if extent > 0.0 { cells / extent } else { 0.0 };
        let mut keys: Vec<(u64, u32)> = (0..count)
            .map(|i| {
                let q = (centre(&bounds(i)) - lo) * scale;
                let cell = |x: Real| x.clamp(0.0, cells) as u64;
                let code = spread(cell(q.x)) | (spread(cell(q.y)) << 1) | (spread(cell(q.z)) << 2);
                (code, i as u32)
            })
            .collect();
        keys.sort_by_key(|&(k, _)| k);
        let order: Vec<u32> = keys.into_iter().map(|(_, i)| i).collect();
        let leaves = count.div_ceil(BUCKET).max(1).next_power_of_two();
        let mut leaf_boxes = vec![EMPTY; leaves];
        for (j, chunk) in order.chunks(BUCKET).enumerate() {
            for &i in chunk {
                let p = bounds(i as usize);
                leaf_boxes[j].mins = leaf_boxes[j].mins.inf(&p.mins);
                leaf_boxes[j].maxs = leaf_boxes[j].maxs.sup(&p.maxs);
            }
        }
        fn go(
            boxes: &mut [WorldAabb],
            leaves: &[WorldAabb],
            i: usize,
            levels: u32,
            first: usize,
        ) -> WorldAabb {
            let b = if levels == 1 {
                leaves[first]
            } else {
                let l = go(boxes, leaves, i + 1, levels - 1, first);
                let r = go(
                    boxes,
                    leaves,
                    i + (1 << (levels - 1)),
                    levels - 1,
                    first + (1 << (levels - 2)),
                );
                WorldAabb {
                    mins: l.mins.inf(&r.mins),
                    maxs: l.maxs.sup(&r.maxs),
                }
            };
            boxes[i] = b;
            b
        }
        let mut boxes = vec![EMPTY; 2 * leaves - 1];
        go(&mut boxes, &leaf_boxes, 0, leaves.trailing_zeros() + 1, 0);
        (boxes, order)
    }

    #[test]
    fn the_build_gives_the_plain_builds_order_and_boxes_exactly() {
        let mut s = 77u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as Real / (1u64 << 53) as Real - 0.5
        };
        for n in [
            0usize, 1, 2, 3, 4, 5, 7, 8, 9, 31, 33, 100, 1000, 4097, 20000, 70000,
        ] {
            for kind in 0..4 {
                // Spread points, a flat sheet, many exact duplicates (ties), and small boxes.
                let prims: Vec<WorldAabb> = (0..n)
                    .map(|i| {
                        let p = match kind {
                            0 => Vec3::new(next(), next(), next()),
                            1 => Vec3::new(next() * 2.0, next() * 2.0, 1e-3 * next()),
                            2 => Vec3::new((i % 5) as Real, 0.5, -((i % 3) as Real)),
                            _ => Vec3::new(next(), next(), next()) * 10.0,
                        };
                        let h = if kind == 3 {
                            Vec3::new(next(), next(), next()).abs() * 0.1
                        } else {
                            Vec3::zeros()
                        };
                        WorldAabb {
                            mins: p - h,
                            maxs: p + h,
                        }
                    })
                    .collect();
                let (tree, order) = build(n, |i| prims[i]);
                let (boxes, want) = reference_build(n, |i| prims[i]);
                assert_eq!(order, want, "n {n} kind {kind}");
                assert_eq!(tree.boxes.len(), boxes.len());
                for (a, b) in tree.boxes.iter().zip(&boxes) {
                    // Bit for bit, the empty padding boxes included.
                    assert!(
                        (0..3).all(|j| a.mins[j].to_bits() == b.mins[j].to_bits()
                            && a.maxs[j].to_bits() == b.maxs[j].to_bits()),
                        "n {n} kind {kind}: {a:?} vs {b:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn nearest_equals_brute_force_and_visits_every_primitive_once_when_unpruned() {
        let mut s = 0x1234_5678_u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as Real / (1u64 << 53) as Real - 0.5
        };
        for n in [1usize, 2, 3, 4, 5, 17, 64, 1000] {
            let pts: Vec<Vec3> = (0..n).map(|_| Vec3::new(next(), next(), next())).collect();
            let (tree, order) = build(n, |i| point_box(pts[i]));
            let mut sorted_seen = vec![0u32; n];
            for &i in &order {
                sorted_seen[i as usize] += 1;
            }
            assert!(
                sorted_seen.iter().all(|&c| c == 1),
                "order is a permutation"
            );
            // Every primitive lies in its bucket's box and in the root.
            for (k, &i) in order.iter().enumerate() {
                let b = tree.leaf_box(k / BUCKET);
                let p = pts[i as usize];
                assert!((0..3).all(|j| b.mins[j] <= p[j] && p[j] <= b.maxs[j]));
                assert_eq!(tree.root().distance(&point_box(p)), 0.0);
            }
            // Unpruned: every primitive once.
            let mut visits = vec![0u32; n];
            tree.nearest(
                Real::INFINITY,
                |_| Real::NEG_INFINITY,
                |r, best| {
                    for k in r {
                        visits[order[k] as usize] += 1;
                    }
                    best
                },
            );
            assert!(visits.iter().all(|&c| c == 1));
            for _ in 0..20 {
                let q = Vec3::new(next(), next(), next()) * 1.5;
                let want = pts
                    .iter()
                    .map(|p| (p - q).norm())
                    .fold(Real::INFINITY, Real::min);
                let qb = point_box(q);
                let got = tree.nearest(
                    Real::INFINITY,
                    |i| segment_box_lower_bound(&q, &q, &qb, tree.node_box(i)),
                    |r, mut best| {
                        for k in r {
                            best = best.min((pts[order[k] as usize] - q).norm());
                        }
                        best
                    },
                );
                assert_eq!(got, want);
                // A bound below the answer finds nothing better than the bound.
                let capped = tree.nearest(
                    want * 0.5,
                    |i| segment_box_lower_bound(&q, &q, &qb, tree.node_box(i)),
                    |r, mut best| {
                        for k in r {
                            best = best.min((pts[order[k] as usize] - q).norm());
                        }
                        best
                    },
                );
                assert_eq!(capped, want * 0.5);
            }
        }
    }

    #[test]
    fn radix_sort_sorts_like_the_standard_sort() {
        let mut s = 5u64;
        for (low, bits) in [(0, 48), (17, 45), (20, 42), (3, 12), (5, 13)] {
            for n in [0usize, 1, 2, 100, 5000] {
                // Keys above their index, as the build writes them.
                let mut keys: Vec<u64> = (0..n)
                    .map(|i| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        // Few distinct high digits, to exercise skipped passes and ties.
                        let mask = ((1 << bits) - 1) & if i % 2 == 0 { 0x7fff } else { !0 };
                        (((s >> 1) & mask) << low) | (i as u64 & ((1 << low) - 1))
                    })
                    .collect();
                let mut want = keys.clone();
                // Stable by key: the index bits below need no sorting of their own.
                want.sort_by_key(|k| k >> low);
                radix_sort(&mut keys, low, bits);
                assert_eq!(keys, want, "low {low} bits {bits} n {n}");
            }
        }
        assert_eq!(key_bits(0), (16, 0));
        assert_eq!(key_bits(1), (16, 0));
        assert_eq!(key_bits(1 << 16), (16, 16));
        assert_eq!(key_bits((1 << 16) + 1), (15, 17));
        assert_eq!(key_bits(100_000), (15, 17));
        assert_eq!(key_bits(1_000_000), (14, 20));
        assert_eq!(key_bits(u32::MAX as usize + 1), (10, 32));
    }

    #[test]
    fn the_oriented_box_holds_its_points_and_its_bound_never_exceeds_their_distance() {
        let mut s = 4242u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as Real / (1u64 << 53) as Real - 0.5
        };
        let mut tight = 0;
        for case in 0..400 {
            // A nearly flat patch (thickness 1 % of its width) along a random normal, or a
            // random cloud with a random (or no) normal.
            let normal = Vec3::new(next(), next(), next());
            let flat = case % 2 == 0;
            let frame = frame_along(&normal);
            let centre = Vec3::new(next(), next(), next()) * 4.0;
            let points: Vec<Vec3> = (0..12)
                .map(|_| {
                    let local = if flat {
                        Vec3::new(next() * 0.1, next() * 0.1, next() * 0.001)
                    } else {
                        Vec3::new(next(), next(), next()) * 0.2
                    };
                    centre + frame.tr_mul(&local)
                })
                .collect();
            let hint = if case % 7 == 3 { Vec3::zeros() } else { normal };
            let obb = OrientedBox::around(&hint, points.iter().copied());
            // Every point inside, and the box's own corners bound the same region.
            for p in &points {
                let q = obb.axes * (p - obb.centre);
                assert!(
                    (0..3).all(|k| q[k].abs() <= obb.half[k]),
                    "{q:?} {:?}",
                    obb.half
                );
            }
            for _ in 0..20 {
                let a = centre + Vec3::new(next(), next(), next()) * 0.8;
                let b = a + Vec3::new(next(), next(), next()) * 0.6;
                let bound = obb.lower_bound(&a, &b);
                let d = b - a;
                let dist = |p: &Vec3| {
                    let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                    (a + d * t - p).norm()
                };
                let nearest = points.iter().map(dist).fold(Real::INFINITY, Real::min);
                assert!(bound <= nearest + 1e-15, "{bound} > {nearest}");
                for c in obb.corners() {
                    assert!(bound <= dist(&c) + 1e-15);
                }
                let aabb = WorldAabb {
                    mins: points
                        .iter()
                        .fold(Vec3::repeat(Real::INFINITY), |m, p| m.inf(p)),
                    maxs: points
                        .iter()
                        .fold(Vec3::repeat(Real::NEG_INFINITY), |m, p| m.sup(p)),
                };
                let seg_box = WorldAabb {
                    mins: a.inf(&b),
                    maxs: a.sup(&b),
                };
                if flat && bound >= segment_box_lower_bound(&a, &b, &seg_box, &aabb) {
                    tight += 1;
                }
            }
        }
        // Along a tilted patch the box is thin where the world-aligned box is not: its bound
        // is the larger for most segments (about two in three here).
        assert!(
            tight > 2400,
            "only {tight} of 4000 flat cases at least the box bound"
        );
        assert!(
            OrientedBox::EMPTY
                .lower_bound(&Vec3::zeros(), &Vec3::x())
                .is_infinite()
        );
        assert_eq!(OrientedBox::EMPTY.corners().count(), 0);
    }

    #[test]
    fn the_segment_box_bound_never_exceeds_the_distance() {
        let mut s = 99u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as Real / (1u64 << 53) as Real - 0.5
        };
        for _ in 0..2000 {
            let a = Vec3::new(next(), next(), next());
            let b = Vec3::new(next(), next(), next());
            let c = Vec3::new(next(), next(), next());
            let h = Vec3::new(next(), next(), next()).abs() * 0.3;
            let node = WorldAabb {
                mins: c - h,
                maxs: c + h,
            };
            let seg_box = WorldAabb {
                mins: a.inf(&b),
                maxs: a.sup(&b),
            };
            let bound = segment_box_lower_bound(&a, &b, &seg_box, &node);
            // Sample points of the box against sampled points of the segment; the bound must
            // stay below every sampled distance.
            for i in 0..=8 {
                let p = a + (b - a) * (i as Real / 8.0);
                for k in 0..27 {
                    let f = Vec3::new(
                        (k % 3) as Real - 1.0,
                        ((k / 3) % 3) as Real - 1.0,
                        (k / 9) as Real - 1.0,
                    );
                    let q = c + h.component_mul(&f);
                    assert!(bound <= (p - q).norm() + 1e-15);
                }
            }
        }
    }
}
