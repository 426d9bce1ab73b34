//! AVD import on a small fixture in AVD's layout that the project writes itself.

use neonav_env::avd::{self, ANNOTATIONS, DEPTH_DIR, IMAGE_STRUCTS, depth_name};
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::{Action, io};

#[test]
fn depth_file_names_follow_avd() {
    assert_eq!(depth_name("000110000010101.jpg"), "000110000010103.png");
    assert_eq!(depth_name("frame.jpg"), "frame.png");
}

#[test]
fn the_mat_file_round_trips_through_the_struct_array_reader() {
    let dir = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(dir.path()).unwrap();
    let (poses, scale) = avd::read_image_structs(&dir.path().join(IMAGE_STRUCTS)).unwrap();
    assert_eq!(scale, 2.0);
    assert_eq!(poses.len(), names.len());
    assert_eq!(poses[0].image_name, names[0]);
    // Position 4 of the 3 × 2 grid is (x = 1, z = 1): 300 mm each, stored divided by scale.
    let p = &poses[4 * 12];
    assert_eq!(p.world_pos, [150.0, 0.0, 150.0]);
}

#[test]
fn an_avd_scene_imports_into_the_scene_format() {
    let src = tempfile::tempdir().unwrap();
    avd::write_fixture(src.path()).unwrap();
    let scene = avd::import(src.path(), "Home_fixture", 16).unwrap();
    assert_eq!(scene.num_views(), 72);
    assert_eq!(scene.meta.source, "avd");
    // World positions in metres: scale · world_pos millimetres.
    let v = scene.view(4 * 12);
    assert!(
        (v.position[0] - 0.3).abs() < 1e-9 && (v.position[1] - 0.3).abs() < 1e-9,
        "{:?}",
        v.position
    );
    // Headings from the direction vectors, 30° apart.
    assert_eq!(scene.view(3).heading, 3);
    assert!((scene.view(3).yaw_deg - 90.0).abs() < 1e-6);
    // Pointers: forward at heading 0 from position 0 reaches position 1; at the grid's edge
    // backward is blocked; at 30° there is no translation, as the fixture's pointers say.
    assert_eq!(scene.next(0, Action::Forward), Some(12));
    assert_eq!(scene.next(0, Action::Backward), None);
    assert_eq!(scene.next(1, Action::Forward), None);
    assert_eq!(scene.panorama(0), Some([0, 3, 6, 9]));
    // Depth resized by nearest neighbour keeps millimetres and the hole in the corner.
    let d = scene.depth(0);
    assert_eq!(d[0], 0);
    assert!(d[5 * 16 + 8] > 1000 && d[5 * 16 + 8] < 1200);
    // Class mask from the boxes; targets where a box covers the central region.
    assert!(scene.meta.classes.iter().any(|c| c == "instance_5"));
    assert!(!scene.meta.targets.is_empty());
    for t in &scene.meta.targets {
        assert!(t.coverage >= 0.1);
    }
    // The imported scene saves, loads and supports the expert.
    let out = tempfile::tempdir().unwrap();
    io::save_scene(out.path(), &scene).unwrap();
    let loaded = io::load_scene(out.path()).unwrap();
    assert_eq!(loaded, scene);
    let experts = SceneExperts::new(&loaded, SuccessCriterion::default());
    assert!(experts.experts.iter().all(|e| e.distance(0).is_some()));
}

#[test]
fn broken_avd_folders_give_clear_errors() {
    // A pointer to an image that is not annotated.
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    let ann_path = src.path().join(ANNOTATIONS);
    let mut ann: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&ann_path).unwrap()).unwrap();
    ann[&names[0]]["forward"] = "missing.jpg".into();
    std::fs::write(&ann_path, serde_json::to_vec(&ann).unwrap()).unwrap();
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(
        msg.contains(ANNOTATIONS) && msg.contains(&format!("{}.forward", names[0])),
        "{msg}"
    );

    // A missing depth image.
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    std::fs::remove_file(src.path().join(DEPTH_DIR).join(depth_name(&names[5]))).unwrap();
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(msg.contains(&depth_name(&names[5])), "{msg}");

    // A damaged MATLAB file.
    let src = tempfile::tempdir().unwrap();
    avd::write_fixture(src.path()).unwrap();
    let mat = src.path().join(IMAGE_STRUCTS);
    let bytes = std::fs::read(&mat).unwrap();
    std::fs::write(&mat, &bytes[..bytes.len() / 3]).unwrap();
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(msg.contains(IMAGE_STRUCTS), "{msg}");
    std::fs::write(&mat, b"not a mat file at all").unwrap();
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(msg.contains(IMAGE_STRUCTS), "{msg}");
}
