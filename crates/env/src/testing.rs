//! Hand-made scenes for tests and examples: small graphs whose right answers can be worked
//! out by hand.

use crate::scene::{
    Camera, Observations, Resolution, SCENE_FORMAT, SCENE_VERSION, Scene, SceneMeta, Target,
    Transitions, View,
};

/// A corridor of `len` positions along +x, 1 m apart, with 4 headings each (0°, 90°, 180°,
/// 270°; rotate_ccw turns 90° here). Forward at heading 0 moves +x, backward −x; every other
/// translation is blocked. One target: the view at the last position facing +x.
pub fn corridor(len: usize) -> Scene {
    corridor_with_images(len, 4)
}

/// [`corridor`] with `side`×`side` images (depth varies per view so views differ).
pub fn corridor_with_images(len: usize, side: u32) -> Scene {
    let headings = 4;
    let id = |p: usize, h: usize| (p * headings + h) as u32;
    let mut views = Vec::new();
    for p in 0..len {
        for h in 0..headings {
            let along = |dp: i64| -> Option<u32> {
                let q = p as i64 + dp;
                (q >= 0 && q < len as i64).then(|| id(q as usize, h))
            };
            let (forward, backward) = match h {
                0 => (along(1), along(-1)),
                2 => (along(-1), along(1)),
                _ => (None, None),
            };
            views.push(View {
                id: id(p, h),
                position: [p as f64, 0.0],
                heading: (h * 3) as u8,
                yaw_deg: h as f64 * 90.0,
                transitions: Transitions {
                    forward,
                    backward,
                    left: None,
                    right: None,
                    rotate_ccw: Some(id(p, (h + 1) % headings)),
                    rotate_cw: Some(id(p, (h + headings - 1) % headings)),
                },
                image: None,
                camera_world: None,
            });
        }
    }
    let n = views.len();
    let res = Resolution::square(side);
    let px = res.pixels();
    Scene {
        meta: SceneMeta {
            format: SCENE_FORMAT.into(),
            version: SCENE_VERSION,
            name: "corridor".into(),
            source: "test".into(),
            seed: None,
            resolution: res,
            camera: Camera::default(),
            step_m: 1.0,
            ceiling_m: None,
            classes: vec!["none".into(), "thing".into()],
            rooms: vec![],
            objects: vec![],
            views,
            targets: vec![Target {
                id: 0,
                view: id(len - 1, 0),
                object: None,
                class: "thing".into(),
                coverage: 0.5,
            }],
            placeholder_images: false,
        },
        observations: Observations {
            resolution: res,
            depth: (0..n * px).map(|i| ((i * 37) % 9000) as u16).collect(),
            rgb: Some(vec![7; n * px * 3]),
            class: Some(vec![1; n * px]),
        },
    }
}

/// A generated dataset of tiny homes in `dir`: one training and one test home with
/// `tasks_per_split` evaluation tasks each (the fixture of tests that need real files).
pub fn tiny_dataset(
    dir: &std::path::Path,
    tasks_per_split: usize,
) -> crate::error::Result<crate::dataset::DatasetMeta> {
    let opts = crate::dataset::GenerateOptions {
        train: 1,
        test: 1,
        tasks_per_split,
        ..crate::dataset::GenerateOptions::default()
    };
    crate::dataset::generate_dataset(
        &crate::generator::GeneratorConfig::tiny(),
        &opts,
        dir,
        |_| {},
    )
}
