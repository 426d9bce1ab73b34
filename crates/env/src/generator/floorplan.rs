//! Rooms, walls and doorways of a procedural home.
//!
//! The home is a rectangle cut into rooms by recursive splits (a binary space partition),
//! so every wall is a straight line. Rooms that share enough wall get a candidate doorway;
//! a random spanning tree of those keeps every room reachable and a few extra doors make
//! loops, as real homes have.

use crate::generator::config::GeneratorConfig;
use crate::geometry::Rect;
use crate::rng::Rng;

/// An interior or outer wall line before doorways are cut out of it.
#[derive(Debug, Clone)]
struct WallLine {
    /// 0: the wall runs along y at x = `at`; 1: it runs along x at y = `at`.
    axis: usize,
    at: f64,
    from: f64,
    to: f64,
}

#[derive(Debug, Clone)]
pub struct Door {
    /// The gap cut out of the wall, as a rectangle over the wall's thickness.
    pub gap: Rect,
    /// Floor area in front of and behind the door that furniture must leave free.
    pub clearance: Rect,
}

#[derive(Debug, Clone)]
pub struct FloorPlan {
    pub outline: Rect,
    pub rooms: Vec<Rect>,
    pub walls: Vec<Rect>,
    pub doors: Vec<Door>,
}

fn snap(x: f64, to: f64) -> f64 {
    (x / to).round() * to
}

pub fn generate(cfg: &GeneratorConfig, rng: &mut Rng) -> FloorPlan {
    let n_rooms = rng.int_in(cfg.rooms_min, cfg.rooms_max);
    let area = n_rooms as f64 * rng.range(11.0, 20.0);
    let aspect = rng.range(1.0, 1.6);
    let clamp = |x: f64| snap(x.clamp(cfg.size_min_m, cfg.size_max_m), 0.05);
    let w = clamp((area * aspect).sqrt());
    let d = clamp(area / w);
    let (w, d) = if rng.chance(0.5) { (w, d) } else { (d, w) };
    let outline = Rect::new([0.0, 0.0], [w, d]);

    let mut rooms = vec![outline];
    let mut lines = vec![
        WallLine {
            axis: 0,
            at: 0.0,
            from: 0.0,
            to: d,
        },
        WallLine {
            axis: 0,
            at: w,
            from: 0.0,
            to: d,
        },
        WallLine {
            axis: 1,
            at: 0.0,
            from: 0.0,
            to: w,
        },
        WallLine {
            axis: 1,
            at: d,
            from: 0.0,
            to: w,
        },
    ];
    let min_side = cfg.room_min_side_m;
    while rooms.len() < n_rooms {
        // Split the largest room that can still be split along its longer side.
        let mut order: Vec<usize> = (0..rooms.len()).collect();
        order.sort_by(|&a, &b| rooms[b].area().total_cmp(&rooms[a].area()));
        let Some(&i) = order
            .iter()
            .find(|&&i| rooms[i].width().max(rooms[i].depth()) >= 2.0 * min_side)
        else {
            break;
        };
        let r = rooms[i];
        let axis = if r.width() >= r.depth() { 0 } else { 1 };
        let (lo, hi) = (r.min[axis], r.max[axis]);
        let len = hi - lo;
        let frac_lo = (min_side / len).max(0.35);
        let frac_hi = 1.0 - frac_lo;
        let cut = snap(lo + len * rng.range(frac_lo, frac_hi.max(frac_lo)), 0.05);
        let (mut a, mut b) = (r, r);
        a.max[axis] = cut;
        b.min[axis] = cut;
        let other = 1 - axis;
        lines.push(WallLine {
            axis,
            at: cut,
            from: r.min[other],
            to: r.max[other],
        });
        rooms[i] = a;
        rooms.push(b);
    }

    let doors = place_doors(cfg, &rooms, rng);
    let walls = cut_walls(cfg, &lines, &doors);
    FloorPlan {
        outline,
        rooms,
        walls,
        doors,
    }
}

/// A shared edge of two rooms: the wall axis, its coordinate and the overlap.
fn shared_edge(a: &Rect, b: &Rect) -> Option<(usize, f64, f64, f64)> {
    const EPS: f64 = 1e-6;
    for axis in 0..2 {
        let other = 1 - axis;
        let touching = if (a.max[axis] - b.min[axis]).abs() < EPS {
            Some(a.max[axis])
        } else if (b.max[axis] - a.min[axis]).abs() < EPS {
            Some(b.max[axis])
        } else {
            None
        };
        if let Some(at) = touching {
            let from = a.min[other].max(b.min[other]);
            let to = a.max[other].min(b.max[other]);
            if to > from {
                return Some((axis, at, from, to));
            }
        }
    }
    None
}

fn place_doors(cfg: &GeneratorConfig, rooms: &[Rect], rng: &mut Rng) -> Vec<Door> {
    let margin = 0.3 + cfg.wall_thickness_m;
    let mut candidates = Vec::new();
    for i in 0..rooms.len() {
        for j in i + 1..rooms.len() {
            if let Some((axis, at, from, to)) = shared_edge(&rooms[i], &rooms[j])
                && to - from >= cfg.door_width_m + 2.0 * margin
            {
                candidates.push((i, j, axis, at, from, to));
            }
        }
    }
    rng.shuffle(&mut candidates);
    // Union–find over rooms: first a spanning tree, then extra doors for loops.
    let mut parent: Vec<usize> = (0..rooms.len()).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut doors = Vec::new();
    for &(i, j, axis, at, from, to) in &candidates {
        let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
        let joins = ri != rj;
        if joins {
            parent[ri] = rj;
        }
        if joins || rng.chance(0.25) {
            let half = cfg.door_width_m / 2.0;
            let center = snap(rng.range(from + margin + half, to - margin - half), 0.05);
            let t = cfg.wall_thickness_m;
            let clear = 0.9;
            let (gap, clearance) = if axis == 0 {
                (
                    Rect::new([at - t, center - half], [at + t, center + half]),
                    Rect::new(
                        [at - clear, center - half - 0.1],
                        [at + clear, center + half + 0.1],
                    ),
                )
            } else {
                (
                    Rect::new([center - half, at - t], [center + half, at + t]),
                    Rect::new(
                        [center - half - 0.1, at - clear],
                        [center + half + 0.1, at + clear],
                    ),
                )
            };
            doors.push(Door { gap, clearance });
        }
    }
    doors
}

/// Turns wall lines into solid wall rectangles with the doorway gaps left open.
fn cut_walls(cfg: &GeneratorConfig, lines: &[WallLine], doors: &[Door]) -> Vec<Rect> {
    let half_t = cfg.wall_thickness_m / 2.0;
    let mut walls = Vec::new();
    for line in lines {
        let other = 1 - line.axis;
        let mut gaps: Vec<(f64, f64)> = doors
            .iter()
            .filter(|d| {
                let c = d.gap.center();
                (c[line.axis] - line.at).abs() < 1e-6
                    && d.gap.min[other] >= line.from - 1e-6
                    && d.gap.max[other] <= line.to + 1e-6
            })
            .map(|d| (d.gap.min[other], d.gap.max[other]))
            .collect();
        gaps.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut start = line.from - half_t;
        let end = line.to + half_t;
        let mut pieces = Vec::new();
        for (g0, g1) in gaps {
            pieces.push((start, g0));
            start = g1;
        }
        pieces.push((start, end));
        for (a, b) in pieces {
            if b - a < 1e-3 {
                continue;
            }
            let mut r = Rect::new([0.0; 2], [0.0; 2]);
            r.min[line.axis] = line.at - half_t;
            r.max[line.axis] = line.at + half_t;
            r.min[other] = a;
            r.max[other] = b;
            walls.push(r);
        }
    }
    walls
}
