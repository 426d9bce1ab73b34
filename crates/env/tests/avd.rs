//! AVD import on a small fixture in AVD's layout that the project writes itself.

use neonav_env::avd::{
    self, ANNOTATIONS, DEFAULT_MIN_COVERAGE, DEPTH_DIR, IMAGE_STRUCTS, ImageSource, ImportOptions,
    RGB_DIR, depth_name,
};
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::{Action, io};

fn import_fixture(options: &ImportOptions) -> (tempfile::TempDir, Vec<String>, avd::Imported) {
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    let imported = avd::import_with(src.path(), "Home_fixture", options, &|_, _| {}).unwrap();
    (src, names, imported)
}

fn edit_annotations(dir: &std::path::Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(ANNOTATIONS);
    let mut ann: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    edit(&mut ann);
    std::fs::write(&path, serde_json::to_vec(&ann).unwrap()).unwrap();
}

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
    // Position 4 of the 3 × 2 grid is (x = 1, z = 1): 300 mm each, and its camera at
    // heading 0 sits 20 mm further along +x; stored divided by scale.
    let p = &poses[4 * 12];
    assert_eq!(p.world_pos, [160.0, 0.0, 150.0]);
}

#[test]
fn an_avd_scene_imports_into_the_scene_format() {
    let src = tempfile::tempdir().unwrap();
    avd::write_fixture(src.path()).unwrap();
    let scene = avd::import(src.path(), "Home_fixture", 16).unwrap();
    // The dead-end position is left out: 6 positions of 12 images remain.
    assert_eq!(scene.num_views(), 72);
    assert_eq!(scene.meta.source, "avd");
    // A position is the mean of its images' camera centres, in metres (scale · world_pos
    // millimetres); each view keeps its own centre in raw units.
    let v = scene.view(4 * 12);
    assert!(
        (v.position[0] - 0.3).abs() < 1e-9 && (v.position[1] - 0.3).abs() < 1e-9,
        "{:?}",
        v.position
    );
    assert_eq!(v.camera_world, Some([160.0, 150.0]));
    assert_eq!(v.image.as_deref(), Some("000110000004901.jpg"));
    for p in 0..6 {
        let at_p: Vec<u32> = (0..72)
            .filter(|&i| scene.view(i).position == scene.view(p * 12).position)
            .collect();
        assert_eq!(at_p, (p * 12..p * 12 + 12).collect::<Vec<_>>());
    }
    // Headings along the rotation cycle, although rounding the real yaws would give
    // views 1 (35°) and 2 (44°) both heading 1.
    assert_eq!(scene.view(3).heading, 3);
    assert!((scene.view(3).yaw_deg - 90.0).abs() < 1e-6);
    assert!((scene.view(2).yaw_deg - 44.0).abs() < 1e-6);
    let headings: Vec<u8> = (0..12).map(|i| scene.view(i).heading).collect();
    assert_eq!(headings, (0..12).collect::<Vec<u8>>());
    // Pointers: forward at heading 0 from position 0 reaches position 1; at the grid's edge
    // backward is blocked; at 30° there is no translation, as the fixture's pointers say.
    assert_eq!(scene.next(0, Action::Forward), Some(12));
    assert_eq!(scene.next(0, Action::Backward), None);
    // Forward from position 2 led to the dead end, which is gone: now a blocked move.
    assert_eq!(scene.next(2 * 12, Action::Forward), None);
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
        assert!(t.coverage >= DEFAULT_MIN_COVERAGE);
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

#[test]
fn the_import_reports_what_it_left_out_and_the_step_it_measured() {
    let (_src, names, imported) = import_fixture(&ImportOptions {
        resolution: 16,
        ..ImportOptions::default()
    });
    let report = &imported.report;
    assert_eq!(report.images, names.len());
    assert_eq!(report.dropped_images, 12);
    assert_eq!(report.positions, 6);
    let step = report.median_step_mm.unwrap();
    assert!((step - 300.0).abs() < 1e-6, "{step}");
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("left out 12 of 84")),
        "{:?}",
        report.warnings
    );
    assert!(!imported.scene.meta.placeholder_images);
}

#[test]
fn a_strict_target_rule_warns_of_few_targets() {
    let (_src, _names, imported) = import_fixture(&ImportOptions {
        resolution: 16,
        min_coverage: 0.99,
        ..ImportOptions::default()
    });
    assert!(imported.scene.meta.targets.len() < avd::FEW_TARGETS);
    assert!(
        imported
            .report
            .warnings
            .iter()
            .any(|w| w.contains("targets reach 99.0%")),
        "{:?}",
        imported.report.warnings
    );
}

#[test]
fn the_metadata_alone_imports_with_placeholder_images() {
    let src = tempfile::tempdir().unwrap();
    avd::write_fixture(src.path()).unwrap();
    let with_images = avd::import(src.path(), "Home_fixture", 16).unwrap();
    std::fs::remove_dir_all(src.path().join(RGB_DIR)).unwrap();
    std::fs::remove_dir_all(src.path().join(DEPTH_DIR)).unwrap();
    let options = ImportOptions {
        resolution: 16,
        images: ImageSource::Placeholder,
        ..ImportOptions::default()
    };
    let scene = avd::import_with(src.path(), "Home_fixture", &options, &|_, _| {})
        .unwrap()
        .scene;
    assert!(scene.meta.placeholder_images);
    assert_eq!(scene.meta.views, with_images.meta.views);
    assert!(scene.depth(0).iter().all(|&d| d == 0));
    // Stand-ins take AVD's size, so the fixture's small boxes cover little of them.
    assert!(scene.meta.targets.len() <= with_images.meta.targets.len());
    // Without the flag, the missing images are an error naming the file.
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(msg.contains(RGB_DIR), "{msg}");
}

#[test]
fn boxes_drawn_on_larger_images_than_the_files_are_refused() {
    // The fixture's images are 64 × 36; boxes as if drawn on AVD's 1920 × 1080.
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    edit_annotations(src.path(), |ann| {
        ann[&names[0]]["bounding_boxes"] = serde_json::json!([[480, 240, 1440, 900, 5, 1]]);
    });
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(
        msg.contains(&format!("{}.bounding_boxes[0]", names[0])) && msg.contains("64×36"),
        "{msg}"
    );

    // A few pixels over the edge, and boxes of zero area, as AVD has: accepted.
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    edit_annotations(src.path(), |ann| {
        ann[&names[0]]["bounding_boxes"] =
            serde_json::json!([[40, 20, 65, 37, 5, 1], [10, 10, 10, 10, 7, 5]]);
    });
    avd::import(src.path(), "x", 16).unwrap();
}

#[test]
fn a_depth_image_of_another_size_than_its_rgb_image_is_refused() {
    let src = tempfile::tempdir().unwrap();
    let names = avd::write_fixture(src.path()).unwrap();
    let depth_path = src.path().join(DEPTH_DIR).join(depth_name(&names[3]));
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(32, 18)
        .save_with_format(&depth_path, image::ImageFormat::Png)
        .unwrap();
    let msg = avd::import(src.path(), "x", 16).unwrap_err().to_string();
    assert!(
        msg.contains(&depth_name(&names[3])) && msg.contains("32×18") && msg.contains("64×36"),
        "{msg}"
    );
}
