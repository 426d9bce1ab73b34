//! The renderer against depths worked out by hand.

use neonav_env::render::{Frame, NoiseConfig, World};
use neonav_env::scene::{Object, Resolution, Room};

const RES: u32 = 64;

/// (class, min corner, max corner, bottom, top) of a prism.
type Solid<'a> = (&'a str, [f64; 2], [f64; 2], f64, f64);

fn world_with(objects: Vec<Solid<'_>>) -> World {
    let mut scene = neonav_env::testing::corridor(1);
    let meta = &mut scene.meta;
    meta.ceiling_m = Some(2.6);
    meta.classes = ["none", "floor", "ceiling", "wall", "table"]
        .map(String::from)
        .to_vec();
    meta.rooms = vec![Room {
        id: 0,
        kind: "room".into(),
        min: [-1.0, -20.0],
        max: [30.0, 20.0],
        wall_color: [200; 3],
        floor_color: [100; 3],
    }];
    meta.objects = objects
        .into_iter()
        .enumerate()
        .map(|(i, (class, min, max, bottom, top))| Object {
            id: i as u32,
            class: class.into(),
            room: Some(0),
            min,
            max,
            bottom_m: bottom,
            top_m: top,
            color: [150; 3],
        })
        .collect();
    World::from_meta(meta).unwrap()
}

struct Image {
    depth: Vec<u16>,
    class: Vec<u8>,
}

fn render(world: &World, noise: Option<(&NoiseConfig, u64)>) -> Image {
    let n = (RES * RES) as usize;
    let (mut depth, mut class, mut rgb) = (vec![0u16; n], vec![0u8; n], vec![0u8; 3 * n]);
    let mut scratch = world.scratch();
    world.render(
        Resolution::square(RES),
        [0.0, 0.0],
        0.0,
        noise,
        &mut scratch,
        Frame {
            depth: &mut depth,
            rgb: Some(&mut rgb),
            class: Some(&mut class),
            instance: None,
        },
    );
    Image { depth, class }
}

/// Tangent of the ray through row r (positive up) for a 90° field of view.
fn v_of(r: u32) -> f64 {
    (RES as f64 / 2.0 - (r as f64 + 0.5)) / (RES as f64 / 2.0)
}

/// Depth of the floor or the ceiling along row r, for a camera 1 m above the floor.
fn floor_or_ceiling(r: u32) -> f64 {
    let v = v_of(r);
    if v < 0.0 { 1.0 / -v } else { 1.6 / v }
}

#[test]
fn a_wall_facing_the_camera_has_the_same_z_depth_in_every_column() {
    let world = world_with(vec![("wall", [3.0, -10.0], [3.1, 10.0], 0.0, 2.6)]);
    let img = render(&world, None);
    for r in 0..RES {
        let expected = floor_or_ceiling(r).min(3.0);
        for c in 0..RES {
            let got = img.depth[(r * RES + c) as usize] as f64 / 1000.0;
            assert!(
                (got - expected).abs() <= 0.0011,
                "row {r} col {c}: {got} vs {expected}"
            );
            let cls = img.class[(r * RES + c) as usize];
            let want = if expected == 3.0 {
                3
            } else if v_of(r) < 0.0 {
                1
            } else {
                2
            };
            assert_eq!(cls, want, "row {r} col {c}");
        }
    }
}

#[test]
fn a_table_seen_from_above_shows_its_top() {
    // Table top 0.75 m high over x in [1.5, 2.5]; camera at 1 m. A row looking down with
    // tan = -0.125 meets the plane z = 0.75 at x = 2: on the top, not the side.
    let world = world_with(vec![
        ("table", [1.5, -0.5], [2.5, 0.5], 0.0, 0.75),
        ("wall", [6.0, -10.0], [6.1, 10.0], 0.0, 2.6),
    ]);
    let img = render(&world, None);
    let c = RES / 2;
    let mut top_rows = 0;
    for r in 0..RES {
        let v = v_of(r);
        let side_z = 1.0 + 1.5 * v; // height where the ray meets the front face x = 1.5
        let floor_first = v < 0.0 && 1.0 / -v < 1.5;
        let (expected, on_table) = if floor_first {
            (1.0 / -v, false)
        } else if (0.0..=0.75).contains(&side_z) {
            (1.5, true)
        } else if side_z > 0.75 && v < 0.0 && (0.75 - 1.0) / v <= 2.5 {
            top_rows += 1;
            ((0.75 - 1.0) / v, true)
        } else {
            (floor_or_ceiling(r).min(6.0), false)
        };
        let got = img.depth[(r * RES + c) as usize] as f64 / 1000.0;
        assert!(
            (got - expected).abs() <= 0.0011,
            "row {r}: {got} vs {expected}"
        );
        assert_eq!(img.class[(r * RES + c) as usize] == 4, on_table, "row {r}");
    }
    assert!(top_rows >= 2, "the top is visible on {top_rows} rows");
}

#[test]
fn beyond_the_maximum_range_there_is_no_return() {
    let world = world_with(vec![("wall", [12.0, -10.0], [12.1, 10.0], 0.0, 2.6)]);
    let img = render(&world, None);
    let c = RES / 2;
    for r in 0..RES {
        let expected = floor_or_ceiling(r);
        let got = img.depth[(r * RES + c) as usize];
        if expected > 10.0 {
            assert_eq!(got, 0, "row {r}");
            assert_eq!(img.class[(r * RES + c) as usize], 0);
        } else {
            assert!((got as f64 / 1000.0 - expected).abs() <= 0.0011);
        }
    }
}

#[test]
fn a_floating_prism_hides_what_is_behind_only_at_its_heights() {
    // A screen from 0.8 m to 1.4 m at x = 2: rows through it see it; rows above and below
    // see past it to the wall at x = 4.
    let world = world_with(vec![
        ("table", [2.0, -1.0], [2.05, 1.0], 0.8, 1.4),
        ("wall", [4.0, -10.0], [4.1, 10.0], 0.0, 2.6),
    ]);
    let img = render(&world, None);
    let c = RES / 2;
    for r in 0..RES {
        let v = v_of(r);
        let z_front = 1.0 + 2.0 * v;
        let expected = if (0.8..=1.4).contains(&z_front) {
            2.0
        } else {
            floor_or_ceiling(r).min(4.0)
        };
        let got = img.depth[(r * RES + c) as usize] as f64 / 1000.0;
        // Rows that graze the screen's bottom or top face land between 2.0 and 2.05.
        assert!(
            (got - expected).abs() <= 0.06,
            "row {r}: {got} vs {expected}"
        );
    }
}

#[test]
fn noise_is_seeded_close_to_the_truth_and_makes_holes() {
    // A far wall (9 m: inside the range, past the drop-out start) and a floor seen at
    // grazing angles near the horizon.
    let world = world_with(vec![("wall", [9.0, -20.0], [9.1, 20.0], 0.0, 2.6)]);
    let clean = render(&world, None);
    let cfg = NoiseConfig {
        seed: 9,
        ..NoiseConfig::default()
    };
    let a = render(&world, Some((&cfg, 1)));
    let b = render(&world, Some((&cfg, 1)));
    let c = render(&world, Some((&cfg, 2)));
    assert_eq!(a.depth, b.depth, "same seed and view: same noise");
    assert_ne!(a.depth, c.depth, "another view: other noise");
    let mut holes = 0;
    let mut diffs = Vec::new();
    for (x, y) in clean.depth.iter().zip(&a.depth) {
        if *y == 0 && *x > 0 {
            holes += 1;
        } else if *x > 0 {
            diffs.push((*y as f64 - *x as f64).abs());
        }
    }
    assert!(holes > 0, "grazing floor and far returns drop out");
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    assert!(mean > 0.5 && mean < 200.0, "mean |noise| {mean} mm");
    // The class mask is not noisy.
    assert_eq!(a.class, clean.class);
}
