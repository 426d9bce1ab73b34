//! Procedural homes in the shape of the Active Vision Dataset: a graph of views with six
//! move transitions each and a depth, RGB and class image per view.
//!
//! Generation is seeded and deterministic: the same seed and configuration give
//! byte-identical files. Every random choice draws from a stream derived from the scene's
//! seed, and rendering (the only parallel step) writes each view's pixels independently.

pub mod config;
mod floorplan;
mod furniture;
mod lattice;
mod targets;

use rayon::prelude::*;

pub use config::GeneratorConfig;
pub use furniture::{FURNITURE_CLASSES, ROOM_KINDS};

use crate::error::{EnvError, Result};
use crate::geometry::Rect;
use crate::render::{Frame, World};
use crate::rng::{Rng, mix_seed};
use crate::scene::{
    Object, Observations, ROTATION_DEG, Resolution, Room, SCENE_FORMAT, SCENE_VERSION, Scene,
    SceneMeta, Transitions, View,
};

/// Class table of procedural scenes: none, floor, ceiling, wall, then the furniture.
pub fn procedural_classes() -> Vec<String> {
    ["none", "floor", "ceiling", "wall"]
        .into_iter()
        .chain(FURNITURE_CLASSES)
        .map(String::from)
        .collect()
}

const WALL_PALETTE: [[u8; 3]; 8] = [
    [222, 208, 180],
    [190, 210, 225],
    [215, 190, 200],
    [200, 220, 190],
    [235, 225, 160],
    [200, 200, 210],
    [230, 200, 170],
    [180, 200, 200],
];

fn floor_color(kind: &str) -> [u8; 3] {
    match kind {
        "kitchen" | "bathroom" => [205, 205, 200],
        "bedroom" => [150, 120, 110],
        "office" => [120, 125, 135],
        _ => [170, 130, 90],
    }
}

/// How many attempts (each with a fresh sub-seed) a scene gets to meet its constraints.
const ATTEMPTS: u64 = 12;

/// Generates one home. The same (`name`, `seed`, `cfg`) always gives the same scene.
pub fn generate_scene(cfg: &GeneratorConfig, name: &str, seed: u64) -> Result<Scene> {
    cfg.validate()?;
    let mut last_reason = String::new();
    for attempt in 0..ATTEMPTS {
        match try_generate(cfg, name, seed, attempt) {
            Ok(scene) => return Ok(scene),
            Err(reason) => {
                tracing::debug!(scene = name, attempt, %reason, "generation attempt rejected");
                last_reason = reason;
            }
        }
    }
    Err(EnvError::Generation(format!(
        "{name}: no home met the constraints in {ATTEMPTS} attempts (last: {last_reason})"
    )))
}

fn try_generate(
    cfg: &GeneratorConfig,
    name: &str,
    seed: u64,
    attempt: u64,
) -> std::result::Result<Scene, String> {
    let mut rng = Rng::new(mix_seed(&[seed, attempt]));
    let plan = floorplan::generate(cfg, &mut rng);

    let (rooms, kinds) = assign_rooms(&plan, &mut rng);
    let objects = place_objects(cfg, &plan, &kinds, &mut rng);
    let views = reachable_views(cfg, &plan, &objects)?;
    let mut meta = SceneMeta {
        format: SCENE_FORMAT.into(),
        version: SCENE_VERSION,
        name: name.into(),
        source: "procedural".into(),
        seed: Some(seed),
        resolution: Resolution::square(cfg.resolution),
        camera: cfg.camera,
        step_m: cfg.step_m,
        ceiling_m: Some(cfg.ceiling_m),
        classes: procedural_classes(),
        rooms,
        objects,
        views,
        targets: Vec::new(),
        placeholder_images: false,
    };
    let world = World::from_meta(&meta).map_err(|e| e.to_string())?;
    let (observations, candidates) = render_all(cfg, &meta, &world, seed);
    meta.targets = targets::select(cfg, &meta, &candidates, &mut rng);
    if meta.targets.len() < cfg.targets_min {
        return Err(format!(
            "{} target views, {} needed",
            meta.targets.len(),
            cfg.targets_min
        ));
    }
    Ok(Scene { meta, observations })
}

/// Each room's kind and colours. The largest room is the living room, each other common
/// kind appears once before any repeats, and a small last room in a home of four or more
/// becomes the bathroom.
fn assign_rooms(plan: &floorplan::FloorPlan, rng: &mut Rng) -> (Vec<Room>, Vec<&'static str>) {
    let mut order: Vec<usize> = (0..plan.rooms.len()).collect();
    order.sort_by(|&a, &b| plan.rooms[b].area().total_cmp(&plan.rooms[a].area()));
    let mut palette: Vec<usize> = (0..WALL_PALETTE.len()).collect();
    rng.shuffle(&mut palette);
    let mut first_kinds = ["kitchen", "bedroom", "office", "dining_room"];
    rng.shuffle(&mut first_kinds);
    let repeats = ["bedroom", "office", "bedroom"];
    let mut kinds = vec![""; plan.rooms.len()];
    for (rank, &i) in order.iter().enumerate() {
        let last = rank + 1 == order.len();
        kinds[i] = if rank == 0 {
            "living_room"
        } else if last && rank >= 3 && plan.rooms[i].area() < 10.0 {
            "bathroom"
        } else if rank - 1 < first_kinds.len() {
            first_kinds[rank - 1]
        } else {
            repeats[(rank - 1 - first_kinds.len()) % repeats.len()]
        };
    }
    let rooms: Vec<Room> = plan
        .rooms
        .iter()
        .enumerate()
        .map(|(i, r)| Room {
            id: i as u32,
            kind: kinds[i].to_string(),
            min: r.min,
            max: r.max,
            wall_color: WALL_PALETTE[palette[i % palette.len()]],
            floor_color: floor_color(kinds[i]),
        })
        .collect();
    (rooms, kinds)
}

/// The walls, then each room's furniture, with ids in that order.
fn place_objects(
    cfg: &GeneratorConfig,
    plan: &floorplan::FloorPlan,
    kinds: &[&str],
    rng: &mut Rng,
) -> Vec<Object> {
    let mut objects = Vec::new();
    for wall in &plan.walls {
        objects.push(Object {
            id: objects.len() as u32,
            class: "wall".into(),
            room: None,
            min: wall.min,
            max: wall.max,
            bottom_m: 0.0,
            top_m: cfg.ceiling_m,
            color: [200, 200, 200],
        });
    }
    let half_t = cfg.wall_thickness_m / 2.0;
    for (i, r) in plan.rooms.iter().enumerate() {
        let interior = r.expand(-half_t);
        for p in furniture::furnish(cfg, kinds[i], interior, &plan.doors, rng) {
            objects.push(Object {
                id: objects.len() as u32,
                class: p.class.into(),
                room: Some(i as u32),
                min: p.rect.min,
                max: p.rect.max,
                bottom_m: p.bottom,
                top_m: p.top,
                color: p.color,
            });
        }
    }
    objects
}

/// The views of the largest connected part of the lattice of free positions; too few of
/// them reject the attempt.
fn reachable_views(
    cfg: &GeneratorConfig,
    plan: &floorplan::FloorPlan,
    objects: &[Object],
) -> std::result::Result<Vec<View>, String> {
    let obstacles: Vec<Rect> = objects.iter().map(|o| Rect::new(o.min, o.max)).collect();
    let lattice = lattice::build(cfg, plan.outline, &obstacles);
    let (kept, transitions) = lattice.largest_component();
    let positions_kept = kept.len() / crate::scene::NUM_HEADINGS;
    if positions_kept < 8 {
        return Err(format!("only {positions_kept} reachable positions"));
    }
    let views = kept
        .iter()
        .zip(&transitions)
        .enumerate()
        .map(|(id, (&(p, h), t))| View {
            id: id as u32,
            position: lattice.positions[p as usize],
            heading: h,
            yaw_deg: h as f64 * ROTATION_DEG,
            transitions: Transitions::from_array(*t),
            image: None,
            camera_world: None,
        })
        .collect();
    Ok(views)
}

/// Renders every view in parallel; also returns each view's target candidate (if any).
fn render_all(
    cfg: &GeneratorConfig,
    meta: &SceneMeta,
    world: &World,
    seed: u64,
) -> (Observations, Vec<Option<targets::Candidate>>) {
    let res = meta.resolution;
    let n = res.pixels();
    let v = meta.views.len();
    let mut depth = vec![0u16; v * n];
    let mut rgb = cfg.store_rgb.then(|| vec![0u8; v * n * 3]);
    let mut class = vec![0u8; v * n];
    let noise = cfg.noise.map(|mut nc| {
        nc.seed = mix_seed(&[seed, nc.seed]);
        nc
    });
    let mut rgb_chunks: Vec<Option<&mut [u8]>> = match rgb.as_mut() {
        Some(buf) => buf.chunks_mut(n * 3).map(Some).collect(),
        None => (0..v).map(|_| None).collect(),
    };
    let candidates: Vec<Option<targets::Candidate>> = depth
        .par_chunks_mut(n)
        .zip(class.par_chunks_mut(n))
        .zip(rgb_chunks.par_iter_mut())
        .enumerate()
        .map_init(
            || (world.scratch(), vec![0u32; n]),
            |(scratch, instance), (i, ((d, c), rgb_out))| {
                let view = &meta.views[i];
                world.render(
                    res,
                    view.position,
                    view.yaw_deg,
                    noise.as_ref().map(|nc| (nc, i as u64)),
                    scratch,
                    Frame {
                        depth: d,
                        rgb: rgb_out.as_deref_mut(),
                        class: Some(c),
                        instance: Some(instance),
                    },
                );
                targets::candidate(cfg, res, i as u32, c, instance)
            },
        )
        .collect();
    drop(rgb_chunks);
    let observations = Observations {
        resolution: res,
        depth,
        rgb,
        class: cfg.store_class.then_some(class),
    };
    (observations, candidates)
}
