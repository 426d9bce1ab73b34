//! Colour for the RGB modality: flat colours per room and object with a fixed light, a
//! floor checker and a little distance fall-off.

use super::{Surface, World};

#[derive(Debug, Clone, Copy)]
pub(super) struct RoomPaint {
    pub min: [f32; 2],
    pub max: [f32; 2],
    pub wall: [f32; 3],
    pub floor: [f32; 3],
}

impl World {
    fn room_at(&self, p: [f32; 2]) -> Option<&RoomPaint> {
        self.rooms
            .iter()
            .find(|r| p[0] >= r.min[0] && p[0] <= r.max[0] && p[1] >= r.min[1] && p[1] <= r.max[1])
    }

    /// Flat colours with a fixed light, a floor checker and a little distance fall-off: cheap,
    /// and enough to tell rooms, objects and faces apart.
    pub(super) fn shade(
        &self,
        surface: Surface,
        hit: [f32; 2],
        near_side: [f32; 2],
        z: f32,
        s: f32,
    ) -> [u8; 3] {
        let (base, light) = match surface {
            Surface::Nothing => return [0, 0, 0],
            Surface::Ceiling => ([235.0, 235.0, 228.0], 0.95),
            Surface::Floor => {
                let floor = self
                    .room_at(hit)
                    .map(|r| r.floor)
                    .unwrap_or([150.0, 140.0, 130.0]);
                let checker = ((hit[0] * 2.0).floor() as i64 + (hit[1] * 2.0).floor() as i64) & 1;
                (floor, if checker == 0 { 0.92 } else { 0.84 })
            }
            Surface::Side { prism, axis, sign } => {
                let p = &self.prisms[prism as usize];
                let base = if p.is_wall {
                    let wall = self.room_at(near_side).map(|r| r.wall).unwrap_or(p.color);
                    // A darker skirting board along the floor.
                    if z < 0.1 { scale(wall, 0.6) } else { wall }
                } else {
                    p.color
                };
                let light = match (axis, sign > 0) {
                    (0, true) => 0.95,
                    (0, false) => 0.7,
                    (_, true) => 0.85,
                    (_, false) => 0.6,
                };
                (base, light)
            }
            Surface::Top { prism } => (self.prisms[prism as usize].color, 1.05),
            Surface::Bottom { prism } => (self.prisms[prism as usize].color, 0.45),
        };
        let fall_off = (1.0 - 0.035 * s).max(0.6);
        scale(base, light * fall_off).map(|c| c as u8)
    }
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    c.map(|x| (x * k).clamp(0.0, 255.0))
}
