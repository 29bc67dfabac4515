//! The spatial hash behind `indexed` look-back: every stored transition, by the body position
//! of its first observation, in columns of tau × tau in the x–y plane.
//!
//! Columns rather than cubes: the body height varies by centimetres while x and y span metres,
//! so a column holds few transitions too high or too low, and a query looks up 3 × 3 columns
//! instead of 3 × 3 × 3 cubes (a hash lookup each) and accepts more of the entries it draws
//! (the disc of radius tau covers 35 % of 3 × 3 columns, the ball 16 % of 27 cubes). Distances
//! are always checked exactly, in 3-D.
//!
//! A query gathers the columns the ball of radius tau can touch (at most 3 × 3) and picks up
//! to k of the transitions inside the ball uniformly without replacement: by scanning when the
//! cells hold few entries, by rejection sampling over the cells' entries when they hold many
//! (falling back to a scan if rejection runs out of draws). Either way the choice is uniform
//! over the neighbours within tau and its cost does not depend on k_h or on the buffer size.
//!
//! The ring calls `remove` for every slot it overwrites, so no entry outlives its transition.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use rand::Rng;

/// Cell coordinates are clamped to ±2^31 cells on each axis; clamping only merges far-away
/// cells, distances are always checked exactly.
const CELL_LIMIT: i64 = (1 << 31) - 1;
/// Entries scanned outright below this count per wanted goal.
const SCAN_PER_GOAL: usize = 32;
/// Rejection draws allowed per wanted goal before falling back to a scan.
const DRAWS_PER_GOAL: usize = 24;

#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    slot: u32,
    pos: [f32; 3],
}

/// Multiply–rotate hash for the packed 64-bit cell keys (SipHash is several times slower and
/// the keys are not attacker-chosen in a way that matters: a collision only costs time).
#[derive(Default)]
pub(crate) struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

/// floor(v / cell) as a cell coordinate. `f32::floor` is a libm call without SSE4.1; the cast
/// truncates toward zero and the comparison corrects negative non-integers.
#[inline]
fn coord(inv_cell: f32, v: f32) -> i64 {
    // Clamped first, so the cast cannot saturate and the correction cannot overflow.
    let x = (v * inv_cell).clamp(-(CELL_LIMIT as f32), CELL_LIMIT as f32);
    let t = x as i64;
    let floor = if (t as f32) > x { t - 1 } else { t };
    floor.clamp(-CELL_LIMIT, CELL_LIMIT)
}

#[inline]
fn pack(cx: i64, cy: i64) -> u64 {
    let m = (1u64 << 32) - 1;
    ((cx as u64) & m) | (((cy as u64) & m) << 32)
}

/// The column of a position.
#[inline]
fn cell_key(inv_cell: f32, p: [f32; 3]) -> u64 {
    pack(coord(inv_cell, p[0]), coord(inv_cell, p[1]))
}

type Cells = HashMap<u64, Vec<Entry>, BuildHasherDefault<CellHasher>>;

#[derive(Clone, Debug)]
pub(crate) struct SpatialIndex {
    tau: f32,
    inv_cell: f32,
    cells: Cells,
    /// Per slot: its index inside its cell's entry list.
    cell_pos: Vec<u32>,
    entries: usize,
}

impl SpatialIndex {
    pub fn new(tau: f32) -> Self {
        Self {
            tau,
            inv_cell: 1.0 / tau,
            cells: Cells::default(),
            cell_pos: Vec::new(),
            entries: 0,
        }
    }

    #[inline]
    fn coord(&self, v: f32) -> i64 {
        coord(self.inv_cell, v)
    }

    #[inline]
    fn key(cx: i64, cy: i64) -> u64 {
        pack(cx, cy)
    }

    #[inline]
    fn key_of(&self, p: [f32; 3]) -> u64 {
        cell_key(self.inv_cell, p)
    }

    pub fn len(&self) -> usize {
        self.entries
    }

    pub fn insert(&mut self, slot: usize, pos: [f32; 3]) {
        self.insert_all(std::iter::once(slot), pos);
    }

    /// Inserts slots that share one position (a step's transitions) with one cell lookup.
    pub fn insert_all(&mut self, slots: impl Iterator<Item = usize>, pos: [f32; 3]) {
        let cell = self.cells.entry(self.key_of(pos)).or_default();
        for slot in slots {
            if slot >= self.cell_pos.len() {
                self.cell_pos.resize(slot + 1, u32::MAX);
            }
            self.cell_pos[slot] = cell.len() as u32;
            cell.push(Entry {
                slot: slot as u32,
                pos,
            });
            self.entries += 1;
        }
    }

    /// Removes `slot`, stored at `pos` (the position it was inserted with).
    #[cfg(test)]
    pub fn remove(&mut self, slot: usize, pos: [f32; 3]) {
        self.remove_all(std::iter::once((slot, pos)));
    }

    /// Removes slots with their positions; a run of slots in one cell (the transitions of one
    /// old step) costs one cell lookup.
    pub fn remove_all(&mut self, slots: impl Iterator<Item = (usize, [f32; 3])>) {
        let mut slots = slots.peekable();
        while let Some(&(_, pos)) = slots.peek() {
            let key = self.key_of(pos);
            let cell = self
                .cells
                .get_mut(&key)
                .expect("a stored slot's cell exists");
            while let Some(&(slot, pos)) = slots.peek() {
                if cell_key(self.inv_cell, pos) != key {
                    break;
                }
                slots.next();
                let at = self.cell_pos[slot] as usize;
                debug_assert_eq!(cell[at].slot as usize, slot);
                cell.swap_remove(at);
                if let Some(moved) = cell.get(at) {
                    self.cell_pos[moved.slot as usize] = at as u32;
                }
                self.cell_pos[slot] = u32::MAX;
                self.entries -= 1;
            }
            if cell.is_empty() {
                self.cells.remove(&key);
            }
        }
    }

    /// Appends to `out` up to `k` distinct slots within tau of `p` (3-D), chosen uniformly
    /// among all of them; returns the entries examined (the query's cost).
    pub fn query(&self, p: [f32; 3], k: usize, rng: &mut impl Rng, out: &mut Vec<u32>) -> usize {
        let start = out.len();
        if k == 0 {
            return 0;
        }
        let tau = self.tau;
        let tau2 = tau * tau;
        // The ball's x–y extent, widened by a few ulps so that f32 rounding of p ± tau never
        // leaves out the column of a neighbour the exact distance test accepts. It spans 3
        // columns, or 4 when a bound falls on a column edge after rounding.
        let reach = |v: f32| tau + (v.abs() + tau) * 4.0 * f32::EPSILON;
        let lo = [p[0] - reach(p[0]), p[1] - reach(p[1])].map(|v| self.coord(v));
        let hi = [p[0] + reach(p[0]), p[1] + reach(p[1])].map(|v| self.coord(v));
        let mut touched: [&[Entry]; 16] = [&[]; 16];
        let mut cells = 0;
        let mut total = 0;
        for cx in lo[0]..=hi[0] {
            for cy in lo[1]..=hi[1] {
                if let Some(cell) = self.cells.get(&Self::key(cx, cy)) {
                    total += cell.len();
                    touched[cells] = cell;
                    cells += 1;
                }
            }
        }
        let touched = &touched[..cells];
        let within = |e: &Entry| {
            let (dx, dy, dz) = (e.pos[0] - p[0], e.pos[1] - p[1], e.pos[2] - p[2]);
            dx * dx + dy * dy + dz * dz <= tau2
        };
        let mut examined = 0;
        if total > SCAN_PER_GOAL * k {
            // Rejection sampling: a uniform entry of the touched cells, kept if within tau and
            // not already chosen. Uniform over the neighbours whenever it completes.
            for _ in 0..DRAWS_PER_GOAL * k {
                examined += 1;
                let mut r = rng.random_range(0..total);
                let cell = touched
                    .iter()
                    .find(|c| {
                        if r < c.len() {
                            true
                        } else {
                            r -= c.len();
                            false
                        }
                    })
                    .expect("r < total");
                let e = cell[r];
                if within(&e) && !out[start..].contains(&e.slot) {
                    out.push(e.slot);
                    if out.len() - start == k {
                        return examined;
                    }
                }
            }
            out.truncate(start);
        }
        // Scan every touched entry, then keep a uniform subset of k.
        for cell in touched {
            out.extend(cell.iter().filter(|e| within(e)).map(|e| e.slot));
        }
        let found = out.len() - start;
        if found > k {
            for i in 0..k {
                let j = rng.random_range(i..found);
                out.swap(start + i, start + j);
            }
            out.truncate(start + k);
        }
        examined + total
    }

    /// The side of a cell and the similarity radius, metres.
    pub fn tau(&self) -> f32 {
        self.tau
    }

    /// Each slot's place in its cell, for slots `0..len`: with the cells' contents this is the
    /// whole state a query's random choice depends on, so a snapshot keeps it. A copy, 4 bytes
    /// per transition (about 0.5 ms at 1,000,000): sharing it copy-on-write like the rest would
    /// put an atomic check on each of the ~30,000 index updates of every episode instead.
    pub fn order(&self, len: usize) -> Vec<u32> {
        self.cell_pos[..len].to_vec()
    }

    /// Puts every cell's entries in the places `order` gives (from [`Self::order`] of the index
    /// this one was rebuilt from), so queries continue exactly as they would have.
    pub fn reorder(&mut self, order: &[u32]) -> Result<(), String> {
        if order.len() != self.entries {
            return Err(format!(
                "index order has {} places for {} entries",
                order.len(),
                self.entries
            ));
        }
        for cell in self.cells.values_mut() {
            cell.sort_by_key(|e| order.get(e.slot as usize).copied().unwrap_or(u32::MAX));
            for (at, e) in cell.iter().enumerate() {
                if order[e.slot as usize] as usize != at {
                    return Err(format!(
                        "index order puts slot {} at {} of a cell of {}",
                        e.slot,
                        order[e.slot as usize],
                        cell.len()
                    ));
                }
                self.cell_pos[e.slot as usize] = at as u32;
            }
        }
        Ok(())
    }

    /// Checks that `slot` is indexed at `pos` exactly once.
    pub fn contains(&self, slot: usize, pos: [f32; 3]) -> bool {
        let Some(&at) = self.cell_pos.get(slot) else {
            return false;
        };
        self.cells
            .get(&self.key_of(pos))
            .and_then(|cell| cell.get(at as usize))
            .is_some_and(|e| e.slot as usize == slot && e.pos == pos)
    }

    /// Every indexed slot, with its position.
    pub fn all(&self) -> impl Iterator<Item = (usize, [f32; 3])> + '_ {
        self.cells
            .values()
            .flatten()
            .map(|e| (e.slot as usize, e.pos))
    }

    pub fn bytes(&self) -> usize {
        let per_cell = std::mem::size_of::<(u64, Vec<Entry>)>() + 1;
        self.cells.capacity() * per_cell
            + self
                .cells
                .values()
                .map(|c| c.capacity() * std::mem::size_of::<Entry>())
                .sum::<usize>()
            + self.cell_pos.capacity() * 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn brute(points: &[[f32; 3]], p: [f32; 3], tau: f32) -> Vec<u32> {
        points
            .iter()
            .enumerate()
            .filter(|(_, q)| {
                let d2: f32 = (0..3).map(|i| (q[i] - p[i]) * (q[i] - p[i])).sum();
                d2 <= tau * tau
            })
            .map(|(i, _)| i as u32)
            .collect()
    }

    #[test]
    fn finds_exactly_the_neighbours_in_sparse_and_dense_regions() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let tau = 0.05;
        let mut index = SpatialIndex::new(tau);
        // A dense cloud near the origin and a sparse one around it.
        let points: Vec<[f32; 3]> = (0..20_000)
            .map(|i| {
                let spread = if i % 2 == 0 { 0.08 } else { 2.0 };
                [
                    rng.random_range(-spread..spread),
                    rng.random_range(-spread..spread),
                    rng.random_range(0.1..0.1 + spread / 4.0),
                ]
            })
            .collect();
        for (slot, &p) in points.iter().enumerate() {
            index.insert(slot, p);
        }
        for _ in 0..200 {
            let p = points[rng.random_range(0..points.len())];
            let all = brute(&points, p, tau);
            let mut out = Vec::new();
            index.query(p, 10, &mut rng, &mut out);
            assert_eq!(out.len(), all.len().min(10), "at {p:?}");
            for s in &out {
                assert!(all.contains(s), "{s} is not within tau of {p:?}");
            }
            let mut dedup = out.clone();
            dedup.sort();
            dedup.dedup();
            assert_eq!(dedup.len(), out.len(), "a slot chosen twice");
        }
    }

    #[test]
    fn cell_coordinates_are_floors() {
        let values = [
            -1.0f32,
            -0.05,
            -0.049,
            -0.0,
            0.0,
            0.049,
            0.05,
            0.1,
            2.97,
            -2.97,
            1e12,
            -1e12,
            1e30,
            -1e30,
            f32::MAX,
            f32::MIN,
        ];
        for v in values {
            let expected = ((v * 20.0).floor() as i64).clamp(-CELL_LIMIT, CELL_LIMIT);
            assert_eq!(coord(20.0, v), expected, "{v}");
        }
    }

    #[test]
    fn a_query_on_a_column_edge_spans_four_columns_and_misses_nothing() {
        // With tau = 0.05, x = 4.1499996 puts x - tau and x + tau on column edges after
        // rounding: the query touches 4 columns on that axis.
        let tau = 0.05;
        let mut index = SpatialIndex::new(tau);
        let centre = [4.1499996f32, 1.0999999, 0.16];
        let mut points = Vec::new();
        for i in -3..=3 {
            for j in -3..=3 {
                points.push([
                    centre[0] + 0.02 * i as f32,
                    centre[1] + 0.02 * j as f32,
                    0.16,
                ]);
            }
        }
        for (slot, &q) in points.iter().enumerate() {
            index.insert(slot, q);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut out = Vec::new();
        index.query(centre, 1000, &mut rng, &mut out);
        out.sort();
        assert_eq!(out, brute(&points, centre, tau));
    }

    #[test]
    fn runs_of_removals_from_one_cell_keep_back_pointers_right() {
        let mut index = SpatialIndex::new(0.05);
        let p = |slot: usize| [0.001 * (slot % 3) as f32, 0.2 * (slot / 40) as f32, 0.1];
        for slot in 0..120 {
            index.insert(slot, p(slot));
        }
        // The oldest 50 go in one call: runs within a cell and across cells.
        index.remove_all((0..50).map(|slot| (slot, p(slot))));
        for slot in 0..120 {
            assert_eq!(index.contains(slot, p(slot)), slot >= 50, "slot {slot}");
        }
        assert_eq!(index.len(), 70);
    }

    #[test]
    fn removal_keeps_back_pointers_right() {
        let mut index = SpatialIndex::new(0.05);
        let p = |i: usize| [0.01 * (i % 7) as f32, 0.0, 0.1];
        for slot in 0..50 {
            index.insert(slot, p(slot));
        }
        for slot in (0..50).step_by(3) {
            index.remove(slot, p(slot));
        }
        for slot in 0..50 {
            assert_eq!(index.contains(slot, p(slot)), slot % 3 != 0, "slot {slot}");
        }
        assert_eq!(index.len(), index.all().count());
    }

    #[test]
    fn the_choice_is_uniform_over_the_neighbours() {
        // 200 neighbours among 1,800 entries just beyond tau in the touched cells: rejection
        // sampling accepts about one draw in ten.
        let mut index = SpatialIndex::new(0.05);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 200;
        for slot in 0..n {
            index.insert(slot, [0.0002 * slot as f32, 0.0, 0.0]);
        }
        for slot in n..2000 {
            index.insert(slot, [0.06 + 0.00002 * slot as f32, 0.0, 0.0]);
        }
        let mut counts = vec![0u32; n];
        let mut out = Vec::new();
        let rounds = 4000;
        let mut by_rejection = 0;
        for _ in 0..rounds {
            out.clear();
            let cost = index.query([0.0, 0.0, 0.0], 5, &mut rng, &mut out);
            by_rejection += usize::from(cost < 1000);
            assert_eq!(out.len(), 5);
            for &s in &out {
                counts[s as usize] += 1;
            }
        }
        assert!(
            by_rejection > rounds * 9 / 10,
            "rejection ran {by_rejection} times"
        );
        // Each neighbour is chosen with probability 5/200: expected 100 per neighbour.
        let expected = rounds as f64 * 5.0 / n as f64;
        let chi2: f64 = counts
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        // 199 degrees of freedom: the 0.999 quantile is 266.
        assert!(chi2 < 266.0, "chi-square {chi2:.1}");
    }
}
