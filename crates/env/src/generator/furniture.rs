//! Furniture: a catalogue of real-sized pieces and a placer that furnishes each room by
//! its kind (bedroom, kitchen, …), against walls and around tables, never in front of a
//! doorway.

use crate::generator::config::GeneratorConfig;
use crate::generator::floorplan::Door;
use crate::geometry::Rect;
use crate::rng::Rng;

/// Furniture classes, in class-id order after none, floor, ceiling and wall.
pub const FURNITURE_CLASSES: [&str; 14] = [
    "table",
    "chair",
    "sofa",
    "bed",
    "nightstand",
    "desk",
    "cabinet",
    "shelf",
    "fridge",
    "counter",
    "tv_stand",
    "tv",
    "plant",
    "toilet",
];

/// Width (along the wall), depth, height ranges in metres, and a base colour.
struct Piece {
    class: &'static str,
    width: (f64, f64),
    depth: (f64, f64),
    height: (f64, f64),
    color: [u8; 3],
}

const CATALOGUE: [Piece; 14] = [
    Piece {
        class: "table",
        width: (1.0, 1.6),
        depth: (0.7, 0.95),
        height: (0.72, 0.77),
        color: [150, 100, 60],
    },
    Piece {
        class: "chair",
        width: (0.42, 0.5),
        depth: (0.42, 0.5),
        height: (0.85, 0.95),
        color: [110, 70, 40],
    },
    Piece {
        class: "sofa",
        width: (1.8, 2.4),
        depth: (0.85, 0.95),
        height: (0.8, 0.9),
        color: [70, 90, 140],
    },
    Piece {
        class: "bed",
        width: (1.4, 1.8),
        depth: (1.95, 2.1),
        height: (0.5, 0.6),
        color: [200, 190, 220],
    },
    Piece {
        class: "nightstand",
        width: (0.4, 0.5),
        depth: (0.38, 0.45),
        height: (0.5, 0.6),
        color: [160, 120, 80],
    },
    Piece {
        class: "desk",
        width: (1.0, 1.4),
        depth: (0.55, 0.7),
        height: (0.72, 0.77),
        color: [180, 160, 120],
    },
    Piece {
        class: "cabinet",
        width: (0.6, 1.0),
        depth: (0.4, 0.55),
        height: (0.8, 1.2),
        color: [120, 110, 100],
    },
    Piece {
        class: "shelf",
        width: (0.8, 1.2),
        depth: (0.3, 0.4),
        height: (1.6, 2.0),
        color: [90, 60, 35],
    },
    Piece {
        class: "fridge",
        width: (0.6, 0.75),
        depth: (0.65, 0.75),
        height: (1.7, 1.9),
        color: [225, 228, 232],
    },
    Piece {
        class: "counter",
        width: (1.2, 2.4),
        depth: (0.6, 0.65),
        height: (0.88, 0.92),
        color: [200, 200, 190],
    },
    Piece {
        class: "tv_stand",
        width: (1.2, 1.6),
        depth: (0.4, 0.45),
        height: (0.45, 0.55),
        color: [60, 50, 45],
    },
    Piece {
        class: "tv",
        width: (0.9, 1.2),
        depth: (0.06, 0.08),
        height: (0.55, 0.7),
        color: [20, 20, 25],
    },
    Piece {
        class: "plant",
        width: (0.3, 0.45),
        depth: (0.3, 0.45),
        height: (0.8, 1.4),
        color: [50, 140, 60],
    },
    Piece {
        class: "toilet",
        width: (0.38, 0.42),
        depth: (0.6, 0.7),
        height: (0.75, 0.8),
        color: [240, 240, 240],
    },
];

fn piece(class: &str) -> &'static Piece {
    CATALOGUE
        .iter()
        .find(|p| p.class == class)
        .expect("catalogue holds every furniture class")
}

/// Room kinds; the largest room is the living room.
pub const ROOM_KINDS: [&str; 6] = [
    "living_room",
    "bedroom",
    "kitchen",
    "office",
    "dining_room",
    "bathroom",
];

/// What a room of a kind holds: (class, how many at least, at most, placement).
#[derive(Clone, Copy, PartialEq)]
enum Place {
    Wall,
    Center,
}

fn furnishing(kind: &str) -> &'static [(&'static str, usize, usize, Place)] {
    match kind {
        "living_room" => &[
            ("sofa", 1, 2, Place::Wall),
            ("tv_stand", 1, 1, Place::Wall),
            ("table", 0, 1, Place::Center),
            ("shelf", 0, 2, Place::Wall),
            ("cabinet", 0, 1, Place::Wall),
            ("plant", 1, 2, Place::Wall),
        ],
        "bedroom" => &[
            ("bed", 1, 1, Place::Wall),
            ("nightstand", 1, 2, Place::Wall),
            ("cabinet", 1, 2, Place::Wall),
            ("desk", 0, 1, Place::Wall),
            ("plant", 0, 1, Place::Wall),
        ],
        "kitchen" => &[
            ("counter", 1, 2, Place::Wall),
            ("fridge", 1, 1, Place::Wall),
            ("table", 0, 1, Place::Center),
            ("cabinet", 0, 1, Place::Wall),
            ("plant", 0, 1, Place::Wall),
        ],
        "office" => &[
            ("desk", 1, 2, Place::Wall),
            ("shelf", 1, 2, Place::Wall),
            ("cabinet", 0, 1, Place::Wall),
            ("sofa", 0, 1, Place::Wall),
            ("plant", 0, 1, Place::Wall),
        ],
        "dining_room" => &[
            ("table", 1, 1, Place::Center),
            ("cabinet", 1, 2, Place::Wall),
            ("shelf", 0, 1, Place::Wall),
            ("plant", 1, 2, Place::Wall),
        ],
        _ => &[
            ("toilet", 1, 1, Place::Wall),
            ("cabinet", 1, 1, Place::Wall),
            ("plant", 0, 1, Place::Wall),
        ],
    }
}

#[derive(Debug, Clone)]
pub struct Placed {
    pub class: &'static str,
    pub rect: Rect,
    pub bottom: f64,
    pub top: f64,
    pub color: [u8; 3],
}

fn jitter_color(rng: &mut Rng, c: [u8; 3]) -> [u8; 3] {
    let k = rng.range(0.8, 1.15);
    c.map(|x| (x as f64 * k + rng.range(-12.0, 12.0)).clamp(0.0, 255.0) as u8)
}

/// Furnishes one room. `interior` is the room's floor inside its walls.
pub fn furnish(
    cfg: &GeneratorConfig,
    kind: &str,
    interior: Rect,
    doors: &[Door],
    rng: &mut Rng,
) -> Vec<Placed> {
    let mut placed: Vec<Placed> = Vec::new();
    let budget = interior.area() * cfg.furniture_density;
    let mut used = 0.0;
    let keep_free: Vec<Rect> = doors.iter().map(|d| d.clearance).collect();
    for &(class, lo, hi, place) in furnishing(kind) {
        let count = rng.int_in(lo, hi);
        for _ in 0..count {
            let p = piece(class);
            let size = [
                rng.range(p.width.0, p.width.1),
                rng.range(p.depth.0, p.depth.1),
            ];
            if used + size[0] * size[1] > budget && lo == 0 {
                continue;
            }
            let height = rng.range(p.height.0, p.height.1);
            let color = jitter_color(rng, p.color);
            let spot = (0..40).find_map(|_| {
                let rect = match place {
                    Place::Wall => against_wall(interior, size, rng),
                    Place::Center => in_center(interior, size, rng),
                }?;
                let free = interior.contains_rect(&rect)
                    && !keep_free.iter().any(|k| k.overlaps(&rect))
                    && !placed.iter().any(|q| q.rect.expand(0.05).overlaps(&rect));
                free.then_some(rect)
            });
            let Some(rect) = spot else { continue };
            used += rect.area();
            placed.push(Placed {
                class,
                rect,
                bottom: 0.0,
                top: height,
                color,
            });
            match class {
                "tv_stand" => place_tv(rect, height, rng, &mut placed),
                "table" => place_chairs(interior, rect, &keep_free, rng, &mut placed),
                "desk" => place_chairs(interior, rect, &keep_free, rng, &mut placed),
                _ => {}
            }
        }
    }
    placed
}

/// A footprint with its back against one of the interior's four walls.
fn against_wall(interior: Rect, size: [f64; 2], rng: &mut Rng) -> Option<Rect> {
    let side = rng.below(4);
    let (w, d) = (size[0], size[1]);
    let gap = 0.02;
    // Along-wall extent and perpendicular depth swap for the east and west walls.
    let (ext_x, ext_y) = if side < 2 { (w, d) } else { (d, w) };
    if ext_x > interior.width() || ext_y > interior.depth() {
        return None;
    }
    let x = rng.range(interior.min[0], interior.max[0] - ext_x);
    let y = rng.range(interior.min[1], interior.max[1] - ext_y);
    let min = match side {
        0 => [x, interior.min[1] + gap],
        1 => [x, interior.max[1] - gap - ext_y],
        2 => [interior.min[0] + gap, y],
        _ => [interior.max[0] - gap - ext_x, y],
    };
    Some(Rect::new(min, [min[0] + ext_x, min[1] + ext_y]))
}

fn in_center(interior: Rect, size: [f64; 2], rng: &mut Rng) -> Option<Rect> {
    let (w, d) = if rng.chance(0.5) {
        (size[0], size[1])
    } else {
        (size[1], size[0])
    };
    let c = interior.center();
    let room = [interior.width(), interior.depth()];
    let jitter = [(room[0] - w) * 0.2, (room[1] - d) * 0.2];
    if jitter[0] < 0.0 || jitter[1] < 0.0 {
        return None;
    }
    let center = [
        c[0] + rng.range(-jitter[0], jitter[0]),
        c[1] + rng.range(-jitter[1], jitter[1]),
    ];
    Some(Rect::from_center(center, [w, d]))
}

/// The screen stands on the stand's top, set back towards the wall side it faces away from.
fn place_tv(stand: Rect, stand_top: f64, rng: &mut Rng, placed: &mut Vec<Placed>) {
    let p = piece("tv");
    let width = rng
        .range(p.width.0, p.width.1)
        .min(stand.width().max(stand.depth()) - 0.1);
    let thick = rng.range(p.depth.0, p.depth.1);
    let c = stand.center();
    let rect = if stand.width() >= stand.depth() {
        Rect::from_center(c, [width, thick])
    } else {
        Rect::from_center(c, [thick, width])
    };
    let height = rng.range(p.height.0, p.height.1);
    placed.push(Placed {
        class: "tv",
        rect,
        bottom: stand_top,
        top: stand_top + height,
        color: p.color,
    });
}

fn place_chairs(
    interior: Rect,
    table: Rect,
    keep_free: &[Rect],
    rng: &mut Rng,
    placed: &mut Vec<Placed>,
) {
    let p = piece("chair");
    let n = rng.int_in(1, 4);
    let c = table.center();
    for k in 0..n {
        let s = rng.range(p.width.0, p.width.1);
        let off = 0.08 + s / 2.0;
        let center = match k {
            0 => [c[0], table.min[1] - off],
            1 => [c[0], table.max[1] + off],
            2 => [table.min[0] - off, c[1]],
            _ => [table.max[0] + off, c[1]],
        };
        let rect = Rect::from_center(center, [s, s]);
        let free = interior.contains_rect(&rect)
            && !keep_free.iter().any(|k| k.overlaps(&rect))
            && !placed.iter().any(|q| q.rect.expand(0.03).overlaps(&rect));
        if free {
            let height = rng.range(p.height.0, p.height.1);
            let color = jitter_color(rng, p.color);
            placed.push(Placed {
                class: "chair",
                rect,
                bottom: 0.0,
                top: height,
                color,
            });
        }
    }
}
