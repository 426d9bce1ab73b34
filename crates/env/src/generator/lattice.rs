//! Reachable positions and the move transitions between them.
//!
//! Positions lie on a lattice of `step_m`; one is reachable when the robot's disc fits
//! there, and a translation is possible when the disc can sweep the straight segment to the
//! neighbour. The move rule, as AVD's image pointers behave: a translation at a heading goes
//! to the neighbouring lattice position (of the 8 around) nearest to the intended end point
//! `position + step · direction`; it is blocked when that neighbour is not reachable, the
//! sweep collides, or it lies farther than `snap_tolerance_m` from the intended end point.
//! At headings of 0°, 90°, 180°, 270° the intended point is a neighbour itself; at 30° off
//! an axis it lies exactly as far (0.26 step) from the axis neighbour as from the diagonal
//! one. Ties go to the shorter move (the axis neighbour), decided on distances rounded to a
//! micrometre so that floating-point noise cannot break the symmetry between a move and
//! its reverse. With the default tolerance of 0.3 m every move at a 30° heading therefore
//! snaps to the axis neighbour nearest in angle.

use crate::action::NUM_MOVES;
use crate::generator::config::GeneratorConfig;
use crate::geometry::{Rect, distance};
use crate::graph;
use crate::scene::{NUM_HEADINGS, ROTATION_DEG};

/// Per heading, the six move targets as (position index, heading).
pub type PositionMoves = [[Option<(u32, u8)>; NUM_MOVES]; NUM_HEADINGS];
/// Kept views as (position, heading), and their transitions by new view id.
pub type Component = (Vec<(u32, u8)>, Vec<[Option<u32>; NUM_MOVES]>);

pub struct Lattice {
    pub positions: Vec<[f64; 2]>,
    /// Per position, per heading: the six move targets as (position index, heading).
    pub moves: Vec<PositionMoves>,
}

/// Offsets of the 8 neighbours in lattice units.
const NEIGHBOURS: [(i64, i64); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

pub fn build(cfg: &GeneratorConfig, outline: Rect, obstacles: &[Rect]) -> Lattice {
    let step = cfg.step_m;
    let r = cfg.robot_radius_m;
    let start = [outline.min[0] + step / 2.0, outline.min[1] + step / 2.0];
    let nx = ((outline.width() - step / 2.0) / step).floor() as i64 + 1;
    let ny = ((outline.depth() - step / 2.0) / step).floor() as i64 + 1;
    let at = |i: i64, j: i64| [start[0] + i as f64 * step, start[1] + j as f64 * step];
    let inside = outline.expand(-r);
    let free_point =
        |p: [f64; 2]| inside.contains(p) && obstacles.iter().all(|o| o.distance_to(p) >= r);

    let mut index = vec![u32::MAX; (nx * ny) as usize];
    let mut cells = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            if free_point(at(i, j)) {
                index[(j * nx + i) as usize] = cells.len() as u32;
                cells.push((i, j));
            }
        }
    }
    let positions: Vec<[f64; 2]> = cells.iter().map(|&(i, j)| at(i, j)).collect();

    // Which of the 8 neighbour sweeps are free, per position.
    let neighbour = |i: i64, j: i64, k: usize| -> Option<u32> {
        let (di, dj) = NEIGHBOURS[k];
        let (ni, nj) = (i + di, j + dj);
        if ni < 0 || nj < 0 || ni >= nx || nj >= ny {
            return None;
        }
        let id = index[(nj * nx + ni) as usize];
        if id == u32::MAX {
            return None;
        }
        let (a, b) = (at(i, j), at(ni, nj));
        let sweep_box = Rect::new(
            [a[0].min(b[0]), a[1].min(b[1])],
            [a[0].max(b[0]), a[1].max(b[1])],
        )
        .expand(r);
        let clear = obstacles
            .iter()
            .filter(|o| o.overlaps(&sweep_box))
            .all(|o| o.distance_to_segment(a, b, 0.02) >= r);
        clear.then_some(id)
    };
    let open: Vec<[Option<u32>; 8]> = cells
        .iter()
        .map(|&(i, j)| std::array::from_fn(|k| neighbour(i, j, k)))
        .collect();

    let moves = positions
        .iter()
        .enumerate()
        .map(|(p, &pos)| {
            std::array::from_fn(|h| {
                let yaw = h as f64 * ROTATION_DEG;
                // forward, backward, left, right: offsets of the travel direction from the heading.
                let mut m = [None; NUM_MOVES];
                for (slot, turn) in [0.0, 180.0, 90.0, -90.0].into_iter().enumerate() {
                    let a = (yaw + turn).to_radians();
                    let goal = [pos[0] + step * a.cos(), pos[1] + step * a.sin()];
                    let (k, d) = nearest_neighbour(pos, goal, step);
                    if d <= cfg.snap_tolerance_m + 1e-9 {
                        m[slot] = open[p][k].map(|q| (q, h as u8));
                    }
                }
                m[4] = Some((p as u32, ((h + 1) % NUM_HEADINGS) as u8));
                m[5] = Some((p as u32, ((h + NUM_HEADINGS - 1) % NUM_HEADINGS) as u8));
                m
            })
        })
        .collect();
    Lattice { positions, moves }
}

/// The lattice neighbour of `pos` nearest to `goal`, and its distance. Distances are
/// compared in whole micrometres and ties go to the straight neighbour before the diagonal,
/// so that rounding never decides which one a move snaps to.
fn nearest_neighbour(pos: [f64; 2], goal: [f64; 2], step: f64) -> (usize, f64) {
    let micrometres = |x: f64| (x * 1e6).round() as i64;
    let candidates = NEIGHBOURS.iter().enumerate().map(|(k, &(di, dj))| {
        let neighbour = [pos[0] + di as f64 * step, pos[1] + dj as f64 * step];
        (k, distance(goal, neighbour))
    });
    let mut best = (0, f64::INFINITY);
    let mut best_key = (i64::MAX, i64::MAX);
    for (k, d) in candidates {
        let (di, dj) = NEIGHBOURS[k];
        let key = (micrometres(d), di.abs() + dj.abs());
        if key < best_key {
            (best, best_key) = ((k, d), key);
        }
    }
    best
}

impl Lattice {
    /// Keeps the largest strongly connected component of the view graph and numbers its
    /// views densely: returns (position, heading) per kept view and their transitions.
    pub fn largest_component(&self) -> Component {
        let view_id = |p: u32, h: u8| p * NUM_HEADINGS as u32 + h as u32;
        let all: Vec<[Option<u32>; NUM_MOVES]> = self
            .moves
            .iter()
            .flat_map(|per_heading| {
                per_heading
                    .iter()
                    .map(|m| m.map(|t| t.map(|(p, h)| view_id(p, h))))
            })
            .collect();
        let keep = graph::largest_scc(&graph::successors(&all));
        let mut new_id = vec![u32::MAX; all.len()];
        for (n, &v) in keep.iter().enumerate() {
            new_id[v as usize] = n as u32;
        }
        let views = keep
            .iter()
            .map(|&v| (v / NUM_HEADINGS as u32, (v % NUM_HEADINGS as u32) as u8))
            .collect();
        // A move into a dropped view would leave the benchmark: it counts as blocked.
        let transitions = keep
            .iter()
            .map(|&v| {
                all[v as usize].map(|t| {
                    t.and_then(|w| (new_id[w as usize] != u32::MAX).then(|| new_id[w as usize]))
                })
            })
            .collect();
        (views, transitions)
    }
}
