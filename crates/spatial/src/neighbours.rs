//! k-nearest and radius neighbourhoods over a fixed set of points (a k-d tree from `kiddo`).
//!
//! Every result is sorted by (squared distance, index), ties included, so that it equals a brute-force search and
//! does not depend on how the tree happened to split the points. Batch queries split the queries into contiguous
//! blocks over scoped threads and concatenate the blocks in order: the output is the same for any thread count.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A coordinate type the index works in (`f32` for tile-local coordinates, `f64` for whole clouds).
pub trait Coord: Copy + PartialOrd + Send + Sync + std::fmt::Debug + 'static {
    #[doc(hidden)]
    type Tree: Send + Sync;
    #[doc(hidden)]
    fn build(points: &[[Self; 3]]) -> Self::Tree;
    #[doc(hidden)]
    fn knn(tree: &Self::Tree, q: &[Self; 3], k: usize, out: &mut Vec<(Self, u32)>);
    #[doc(hidden)]
    fn within(tree: &Self::Tree, q: &[Self; 3], r2: Self, out: &mut Vec<(Self, u32)>);
    /// Squared distance.
    fn dist2(a: &[Self; 3], b: &[Self; 3]) -> Self;
    /// Conversion for radii given in f64.
    fn from_f64(v: f64) -> Self;
    /// Conversion to f64.
    fn to_f64(self) -> f64;
}

macro_rules! impl_coord {
    ($t:ty) => {
        impl Coord for $t {
            type Tree = Option<ImmutableKdTree<$t, 3>>;
            fn build(points: &[[$t; 3]]) -> Self::Tree {
                if points.is_empty() {
                    None
                } else {
                    Some(ImmutableKdTree::new_from_slice(points).expect("a k-d tree over a non-empty slice"))
                }
            }
            fn knn(tree: &Self::Tree, q: &[$t; 3], k: usize, out: &mut Vec<($t, u32)>) {
                let (Some(tree), Some(k)) = (tree, NonZero::new(k)) else {
                    return;
                };
                let r = tree.query(q).nearest_n::<SquaredEuclidean<$t>>(k).execute();
                out.extend(r.into_iter().map(|r| (r.distance, r.item)));
            }
            fn within(tree: &Self::Tree, q: &[$t; 3], r2: $t, out: &mut Vec<($t, u32)>) {
                let Some(tree) = tree else { return };
                let r = tree
                    .query(q)
                    .within::<SquaredEuclidean<$t>>(r2)
                    .unsorted()
                    .execute();
                out.extend(r.into_iter().map(|r| (r.distance, r.item)));
            }
            #[inline]
            fn dist2(a: &[$t; 3], b: &[$t; 3]) -> $t {
                let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
            }
            fn from_f64(v: f64) -> $t {
                v as $t
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}

impl_coord!(f32);
impl_coord!(f64);

/// One neighbour: its index in the indexed slice and its squared distance to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour<A> {
    /// Position in the slice the index was built from.
    pub index: u32,
    /// Squared Euclidean distance.
    pub dist2: A,
}

/// Neighbour lists of many queries in one flat layout: query `i` owns `items[offsets[i]..offsets[i + 1]]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Neighbourhoods<A> {
    /// `queries + 1` offsets into `items`.
    pub offsets: Vec<usize>,
    /// All neighbours, query by query, each list sorted by (distance, index).
    pub items: Vec<Neighbour<A>>,
}

impl<A: Copy> Neighbourhoods<A> {
    /// Number of queries.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// True when there is no query.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The neighbours of query `i`.
    pub fn of(&self, i: usize) -> &[Neighbour<A>] {
        &self.items[self.offsets[i]..self.offsets[i + 1]]
    }
}

/// A k-d tree over points, answering k-NN and radius queries.
pub struct PointIndex<A: Coord> {
    points: Vec<[A; 3]>,
    tree: A::Tree,
}

fn sort_neighbours<A: Coord>(v: &mut [(A, u32)]) {
    v.sort_unstable_by(|a, b| {
        a.0.partial_cmp(&b.0)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.1.cmp(&b.1))
    });
}

impl<A: Coord> PointIndex<A> {
    /// Builds the index (the points are copied).
    pub fn new(points: &[[A; 3]]) -> PointIndex<A> {
        PointIndex {
            points: points.to_vec(),
            tree: A::build(points),
        }
    }

    /// The indexed points.
    pub fn points(&self) -> &[[A; 3]] {
        &self.points
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Replaces the tree's distances by this crate's own [`Coord::dist2`], so that results are bit-identical to
    /// [`brute`] whatever order of operations the tree used.
    fn exact(&self, q: &[A; 3], raw: &mut [(A, u32)]) {
        for r in raw.iter_mut() {
            r.0 = A::dist2(&self.points[r.1 as usize], q);
        }
        sort_neighbours(raw);
    }

    /// The `k` nearest points to `q` (fewer if the index is smaller), optionally only those within `max_dist`,
    /// sorted by (distance, index). Replaces the content of `out`.
    pub fn knn(&self, q: &[A; 3], k: usize, max_dist: Option<A>, out: &mut Vec<Neighbour<A>>) {
        out.clear();
        let k = k.min(self.points.len());
        if k == 0 {
            return;
        }
        let mut raw = Vec::with_capacity(k + 1);
        // One extra neighbour shows whether the k-th distance is (nearly) tied; if so, take every point up to that
        // distance and let the index order decide, as a brute-force search would.
        A::knn(&self.tree, q, (k + 1).min(self.points.len()), &mut raw);
        self.exact(q, &mut raw);
        if raw.len() > k && raw[k].0.to_f64() <= raw[k - 1].0.to_f64() * (1.0 + TIE_EPS) + f64::MIN_POSITIVE {
            let dk = raw[k - 1].0;
            raw.clear();
            A::within(
                &self.tree,
                q,
                A::from_f64(dk.to_f64() * (1.0 + TIE_EPS) + f64::MIN_POSITIVE),
                &mut raw,
            );
            self.exact(q, &mut raw);
            raw.retain(|r| r.0 <= dk);
        }
        raw.truncate(k);
        if let Some(m) = max_dist {
            let m2 = sq(m);
            raw.retain(|r| r.0 <= m2);
        }
        out.extend(raw.into_iter().map(|(d, i)| Neighbour { index: i, dist2: d }));
    }

    /// The `m` points nearest to `q` as the tree ranks them, with this crate's own squared distances, in no
    /// particular order: every point left out is at least as far, by the tree's rounding, as the farthest given.
    pub(crate) fn nearest_unordered(&self, q: &[A; 3], m: usize, out: &mut Vec<Neighbour<A>>) {
        out.clear();
        let mut raw = Vec::with_capacity(m);
        A::knn(&self.tree, q, m.min(self.points.len()), &mut raw);
        out.extend(raw.into_iter().map(|(_, i)| Neighbour {
            index: i,
            dist2: A::dist2(&self.points[i as usize], q),
        }));
    }

    /// Every point within `radius` of `q` (inclusive), sorted by (distance, index). Replaces the content of `out`.
    pub fn within(&self, q: &[A; 3], radius: A, out: &mut Vec<Neighbour<A>>) {
        self.within_unordered(q, radius, out);
        out.sort_unstable_by(|a, b| {
            a.dist2
                .partial_cmp(&b.dist2)
                .unwrap_or(std::cmp::Ordering::Equal)
                .then(a.index.cmp(&b.index))
        });
    }

    /// [`within`](Self::within) in the tree's own order: the same set, for callers that impose their own order.
    pub fn within_unordered(&self, q: &[A; 3], radius: A, out: &mut Vec<Neighbour<A>>) {
        out.clear();
        let r2 = sq(radius);
        let mut raw = Vec::new();
        A::within(
            &self.tree,
            q,
            A::from_f64(r2.to_f64() * (1.0 + TIE_EPS) + f64::MIN_POSITIVE),
            &mut raw,
        );
        out.extend(raw.into_iter().filter_map(|(_, i)| {
            let d = A::dist2(&self.points[i as usize], q);
            (d <= r2).then_some(Neighbour { index: i, dist2: d })
        }));
    }

    /// [`knn`](Self::knn) for many queries over `threads` threads; the result does not depend on `threads`.
    pub fn batch_knn(&self, queries: &[[A; 3]], k: usize, max_dist: Option<A>, threads: usize) -> Neighbourhoods<A> {
        batch(queries, threads, |q, out| self.knn(q, k, max_dist, out))
    }

    /// [`within`](Self::within) for many queries over `threads` threads; the result does not depend on `threads`.
    pub fn batch_within(&self, queries: &[[A; 3]], radius: A, threads: usize) -> Neighbourhoods<A> {
        batch(queries, threads, |q, out| self.within(q, radius, out))
    }
}

/// Squared in the coordinate type itself, as [`brute`] does.
fn sq<A: Coord>(v: A) -> A {
    let z = [A::from_f64(0.0); 3];
    A::dist2(&[v, z[1], z[2]], &z)
}

/// Relative slack on distances handed to the tree, covering its rounding differences from [`Coord::dist2`].
const TIE_EPS: f64 = 1e-5;

/// Runs `query` over contiguous blocks of `queries` in scoped threads and concatenates the blocks in order.
fn batch<A, F>(queries: &[[A; 3]], threads: usize, query: F) -> Neighbourhoods<A>
where
    A: Coord,
    F: Fn(&[A; 3], &mut Vec<Neighbour<A>>) + Sync,
{
    let threads = threads.clamp(1, queries.len().max(1));
    let block = queries.len().div_ceil(threads).max(1);
    let run = |qs: &[[A; 3]]| {
        let mut part = Neighbourhoods {
            offsets: vec![0],
            items: Vec::new(),
        };
        let mut tmp = Vec::new();
        for q in qs {
            query(q, &mut tmp);
            part.items.extend_from_slice(&tmp);
            part.offsets.push(part.items.len());
        }
        part
    };
    let parts: Vec<Neighbourhoods<A>> = if threads == 1 {
        vec![run(queries)]
    } else {
        std::thread::scope(|s| {
            let handles: Vec<_> = queries.chunks(block).map(|qs| s.spawn(move || run(qs))).collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("neighbour query thread"))
                .collect()
        })
    };
    let mut all = Neighbourhoods {
        offsets: vec![0],
        items: Vec::new(),
    };
    for p in parts {
        let base = all.items.len();
        all.items.extend_from_slice(&p.items);
        all.offsets.extend(p.offsets[1..].iter().map(|o| o + base));
    }
    all
}

/// Brute-force k-NN and radius search, the reference the index is tested against.
pub mod brute {
    use super::{sort_neighbours, Coord, Neighbour};

    /// The `k` nearest points, sorted by (distance, index).
    pub fn knn<A: Coord>(points: &[[A; 3]], q: &[A; 3], k: usize) -> Vec<Neighbour<A>> {
        let mut all: Vec<(A, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (A::dist2(p, q), i as u32))
            .collect();
        sort_neighbours(&mut all);
        all.truncate(k);
        all.into_iter().map(|(d, i)| Neighbour { index: i, dist2: d }).collect()
    }

    /// Every point within `radius` (inclusive), sorted by (distance, index).
    pub fn within<A: Coord>(points: &[[A; 3]], q: &[A; 3], radius: A) -> Vec<Neighbour<A>> {
        let r2 = super::sq(radius);
        let mut all: Vec<(A, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (A::dist2(p, q), i as u32))
            .filter(|(d, _)| *d <= r2)
            .collect();
        sort_neighbours(&mut all);
        all.into_iter().map(|(d, i)| Neighbour { index: i, dist2: d }).collect()
    }
}
