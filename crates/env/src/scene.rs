//! The scene model: a graph of views, each with a position, a heading, six move transitions
//! and an image per modality.
//!
//! Nothing here assumes a lattice. Procedural homes happen to place views on one, but
//! imported AVD scenes are irregular and asymmetric, and everything downstream (expert,
//! episodes, model inputs) only follows the stored transitions.

use serde::{Deserialize, Serialize};

use crate::action::{Action, NUM_MOVES};

/// Headings per position in procedural scenes (30° apart).
pub const NUM_HEADINGS: usize = 12;
/// Degrees per rotate_ccw / rotate_cw.
pub const ROTATION_DEG: f64 = 30.0;
/// File format tag and version written into every scene.json.
pub const SCENE_FORMAT: &str = "neonav-scene";
pub const SCENE_VERSION: u32 = 1;
/// Class names every procedural scene uses for the non-object surfaces.
pub const CLASS_NONE: u8 = 0;
pub const CLASS_FLOOR: u8 = 1;
pub const CLASS_CEILING: u8 = 2;
pub const CLASS_WALL: u8 = 3;

/// The six move transitions of a view: the id of the view reached, or `None` when blocked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transitions {
    pub forward: Option<u32>,
    pub backward: Option<u32>,
    pub left: Option<u32>,
    pub right: Option<u32>,
    pub rotate_ccw: Option<u32>,
    pub rotate_cw: Option<u32>,
}

impl Transitions {
    pub fn from_array(a: [Option<u32>; NUM_MOVES]) -> Self {
        Self {
            forward: a[0],
            backward: a[1],
            left: a[2],
            right: a[3],
            rotate_ccw: a[4],
            rotate_cw: a[5],
        }
    }

    pub fn to_array(&self) -> [Option<u32>; NUM_MOVES] {
        [
            self.forward,
            self.backward,
            self.left,
            self.right,
            self.rotate_ccw,
            self.rotate_cw,
        ]
    }

    /// The view a move reaches; `None` for a blocked move and for stop.
    pub fn get(&self, action: Action) -> Option<u32> {
        match action {
            Action::Forward => self.forward,
            Action::Backward => self.backward,
            Action::Left => self.left,
            Action::Right => self.right,
            Action::RotateCcw => self.rotate_ccw,
            Action::RotateCw => self.rotate_cw,
            Action::Stop => None,
        }
    }
}

/// One camera pose of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct View {
    pub id: u32,
    /// Metres, in the scene's floor plane (x east, y north).
    pub position: [f64; 2],
    /// Heading index; procedural scenes use `heading * 30°` counter-clockwise from +x.
    pub heading: u8,
    /// The exact yaw in degrees, counter-clockwise from +x (AVD views are not quantised).
    pub yaw_deg: f64,
    pub transitions: Transitions,
    /// The source image's name, for scenes imported from files (AVD's `…0101.jpg`): task
    /// lists name starts and goals by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// This image's own camera centre in the source's raw floor coordinates (AVD's
    /// `world_pos` x and z, before `scale`). AVD's camera sits off the robot's axis, so
    /// the headings at one position have centres a few centimetres apart; the paper's
    /// success rule measures between these.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_world: Option<[f64; 2]>,
}

/// A room of a procedural home (axis-aligned rectangle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    pub id: u32,
    pub kind: String,
    pub min: [f64; 2],
    pub max: [f64; 2],
    pub wall_color: [u8; 3],
    pub floor_color: [u8; 3],
}

/// A solid of the scene: a vertical prism over an axis-aligned rectangle, from `bottom_m`
/// to `top_m` above the floor. Walls are objects of class `wall`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    pub id: u32,
    pub class: String,
    pub room: Option<u32>,
    pub min: [f64; 2],
    pub max: [f64; 2],
    pub bottom_m: f64,
    pub top_m: f64,
    pub color: [u8; 3],
}

/// A navigation goal: a view whose front image shows an object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub id: u32,
    pub view: u32,
    pub object: Option<u32>,
    pub class: String,
    /// Share of the image's central region covered by the object's class.
    pub coverage: f64,
}

/// Pinhole camera shared by every view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub height_m: f64,
    pub hfov_deg: f64,
    pub vfov_deg: f64,
    pub max_depth_m: f64,
}

impl Default for Camera {
    fn default() -> Self {
        Self {
            height_m: 1.0,
            hfov_deg: 90.0,
            vfov_deg: 90.0,
            max_depth_m: 10.0,
        }
    }
}

/// Image size of every view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resolution {
    pub width: u32,
    pub height: u32,
}

impl Resolution {
    pub fn square(side: u32) -> Self {
        Self {
            width: side,
            height: side,
        }
    }
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Everything of a scene but its images: the contents of `scene.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneMeta {
    pub format: String,
    pub version: u32,
    pub name: String,
    /// `procedural` or `avd`.
    pub source: String,
    pub seed: Option<u64>,
    pub resolution: Resolution,
    pub camera: Camera,
    /// The translation step of a move, in metres.
    pub step_m: f64,
    pub ceiling_m: Option<f64>,
    /// Class id → name, for the class mask.
    pub classes: Vec<String>,
    pub rooms: Vec<Room>,
    pub objects: Vec<Object>,
    pub views: Vec<View>,
    pub targets: Vec<Target>,
    /// The images are blank stand-ins (an AVD import from the metadata alone): the graph,
    /// poses and targets are real, so graph-only baselines run, but no learned policy
    /// can see anything.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub placeholder_images: bool,
}

/// Per-view images, view-major: `depth[v*H*W + r*W + c]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Observations {
    pub resolution: Resolution,
    /// Millimetres, 0 = no return.
    pub depth: Vec<u16>,
    /// Row-major RGB triplets.
    pub rgb: Option<Vec<u8>>,
    /// Class ids into `SceneMeta::classes`.
    pub class: Option<Vec<u8>>,
}

/// Which image channels a model sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Modality {
    /// depth / max_depth and the valid mask (depth > 0): 2 channels.
    #[default]
    Depth,
    /// RGB / 255: 3 channels.
    Rgb,
    /// RGB then the two depth channels: 5 channels.
    RgbD,
}

impl Modality {
    pub fn channels(self) -> usize {
        match self {
            Modality::Depth => 2,
            Modality::Rgb => 3,
            Modality::RgbD => 5,
        }
    }
}

/// Appends one image's network input, channel-major: RGB / 255 (for `Rgb` and `RgbD`),
/// then depth / max_depth clipped to 1 and the valid mask (for `Depth` and `RgbD`). `None`
/// when the modality needs RGB and there is none. Scenes and trajectory shards share it,
/// so a learner sees exactly what a local trainer sees.
pub fn model_input_into(
    depth: &[u16],
    rgb: Option<&[u8]>,
    max_depth_m: f32,
    modality: Modality,
    out: &mut Vec<f32>,
) -> Option<()> {
    if matches!(modality, Modality::Rgb | Modality::RgbD) {
        let rgb = rgb?;
        for channel in 0..3 {
            out.extend(
                rgb.iter()
                    .skip(channel)
                    .step_by(3)
                    .map(|&v| v as f32 / 255.0),
            );
        }
    }
    if matches!(modality, Modality::Depth | Modality::RgbD) {
        let scale = 1.0 / (max_depth_m * 1000.0);
        out.extend(depth.iter().map(|&d| (d as f32 * scale).min(1.0)));
        out.extend(depth.iter().map(|&d| if d > 0 { 1.0 } else { 0.0 }));
    }
    Some(())
}

/// A scene with its images.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub meta: SceneMeta,
    pub observations: Observations,
}

impl Scene {
    pub fn name(&self) -> &str {
        &self.meta.name
    }

    /// Every view's six transitions, indexed by view id: the form the graph algorithms
    /// take.
    pub fn transition_table(&self) -> Vec<[Option<u32>; NUM_MOVES]> {
        self.meta
            .views
            .iter()
            .map(|v| v.transitions.to_array())
            .collect()
    }

    pub fn num_views(&self) -> usize {
        self.meta.views.len()
    }

    pub fn view(&self, id: u32) -> &View {
        &self.meta.views[id as usize]
    }

    /// The view a move leads to, or `None` when it is blocked (a collision) or for stop.
    pub fn next(&self, view: u32, action: Action) -> Option<u32> {
        self.view(view).transitions.get(action)
    }

    /// The agent's observation at a view: the view and the views reached by rotate_ccw ×3,
    /// ×6 and ×9 (0°, 90°, 180°, 270° counter-clockwise), AVD's convention. `None` if the
    /// rotation chain is broken (never for a validated scene).
    pub fn panorama(&self, view: u32) -> Option<[u32; 4]> {
        let mut out = [view; 4];
        let mut current = view;
        for slot in out.iter_mut().skip(1) {
            for _ in 0..3 {
                current = self.next(current, Action::RotateCcw)?;
            }
            *slot = current;
        }
        Some(out)
    }

    pub fn target(&self, id: u32) -> &Target {
        &self.meta.targets[id as usize]
    }

    fn pixel_range(&self, view: u32) -> std::ops::Range<usize> {
        let n = self.observations.resolution.pixels();
        view as usize * n..(view as usize + 1) * n
    }

    pub fn depth(&self, view: u32) -> &[u16] {
        &self.observations.depth[self.pixel_range(view)]
    }

    pub fn rgb(&self, view: u32) -> Option<&[u8]> {
        let r = self.pixel_range(view);
        self.observations
            .rgb
            .as_ref()
            .map(|rgb| &rgb[r.start * 3..r.end * 3])
    }

    pub fn class_mask(&self, view: u32) -> Option<&[u8]> {
        let r = self.pixel_range(view);
        self.observations.class.as_ref().map(|c| &c[r])
    }

    /// The model input of one view, channel-major `[C, H, W]` as f32, appended to `out`.
    /// Returns `None` when the scene lacks RGB and the modality needs it.
    pub fn model_input_into(
        &self,
        view: u32,
        modality: Modality,
        out: &mut Vec<f32>,
    ) -> Option<()> {
        model_input_into(
            self.depth(view),
            self.rgb(view),
            self.meta.camera.max_depth_m as f32,
            modality,
            out,
        )
    }

    pub fn model_input(&self, view: u32, modality: Modality) -> Option<Vec<f32>> {
        let mut out =
            Vec::with_capacity(modality.channels() * self.observations.resolution.pixels());
        self.model_input_into(view, modality, &mut out)?;
        Some(out)
    }

    /// The scene's graph and metadata with the images dropped.
    pub fn without_images(self) -> Scene {
        Scene {
            observations: Observations {
                resolution: self.observations.resolution,
                depth: Vec::new(),
                rgb: None,
                class: None,
            },
            meta: self.meta,
        }
    }

    /// Id of a class name in this scene's class table.
    pub fn class_id(&self, name: &str) -> Option<u8> {
        self.meta
            .classes
            .iter()
            .position(|c| c == name)
            .map(|i| i as u8)
    }
}

/// Smallest absolute difference of two yaw angles, in degrees, in [0, 180].
pub fn yaw_difference_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_difference_wraps() {
        assert_eq!(yaw_difference_deg(350.0, 10.0), 20.0);
        assert_eq!(yaw_difference_deg(0.0, 180.0), 180.0);
        assert_eq!(yaw_difference_deg(-90.0, 90.0), 180.0);
        assert_eq!(yaw_difference_deg(30.0, 60.0), 30.0);
    }
}
