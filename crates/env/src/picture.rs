//! Pictures a person would rather look at than read: the top-down map of a scene (walls,
//! furniture, reachable positions, targets, optionally a path) and the images of a view.

use image::{Rgb, RgbImage};

use crate::geometry::Rect;
use crate::scene::Scene;

/// A path to draw over the map: visited positions, start, goal and end.
#[derive(Debug, Clone, Default)]
pub struct PathOverlay {
    pub points: Vec<[f64; 2]>,
    pub start: Option<[f64; 2]>,
    pub goal: Option<[f64; 2]>,
    pub end: Option<[f64; 2]>,
}

/// Fixed colours for class ids, then a hash for anything beyond.
pub fn class_color(id: u8) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 18] = [
        [0, 0, 0],
        [120, 100, 80],
        [230, 230, 220],
        [160, 160, 170],
        [230, 120, 40],
        [200, 60, 60],
        [60, 90, 200],
        [170, 120, 230],
        [240, 200, 60],
        [60, 180, 170],
        [140, 90, 40],
        [100, 60, 30],
        [200, 230, 240],
        [150, 200, 80],
        [80, 60, 60],
        [30, 30, 40],
        [40, 170, 60],
        [250, 160, 200],
    ];
    PALETTE.get(id as usize).copied().unwrap_or_else(|| {
        let h = (id as u32).wrapping_mul(2_654_435_761);
        [(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8]
    })
}

struct Canvas {
    img: RgbImage,
    origin: [f64; 2],
    top: f64,
    scale: f64,
}

impl Canvas {
    fn px(&self, p: [f64; 2]) -> (f64, f64) {
        (
            (p[0] - self.origin[0]) * self.scale,
            (self.top - p[1]) * self.scale,
        )
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    fn fill_rect(&mut self, r: &Rect, c: [u8; 3]) {
        let (x0, y1) = self.px(r.min);
        let (x1, y0) = self.px(r.max);
        for y in y0.round() as i64..(y1.round() as i64).max(y0.round() as i64 + 1) {
            for x in x0.round() as i64..(x1.round() as i64).max(x0.round() as i64 + 1) {
                self.put(x, y, c);
            }
        }
    }

    fn outline_rect(&mut self, r: &Rect, c: [u8; 3]) {
        let (x0, y1) = self.px(r.min);
        let (x1, y0) = self.px(r.max);
        let (x0, x1, y0, y1) = (
            x0.round() as i64,
            x1.round() as i64,
            y0.round() as i64,
            y1.round() as i64,
        );
        for x in x0..=x1 {
            self.put(x, y0, c);
            self.put(x, y1, c);
        }
        for y in y0..=y1 {
            self.put(x0, y, c);
            self.put(x1, y, c);
        }
    }

    fn disc(&mut self, p: [f64; 2], radius_px: f64, c: [u8; 3]) {
        let (cx, cy) = self.px(p);
        let r = radius_px.ceil() as i64;
        for dy in -r..=r {
            for dx in -r..=r {
                if ((dx * dx + dy * dy) as f64) <= radius_px * radius_px {
                    self.put(cx.round() as i64 + dx, cy.round() as i64 + dy, c);
                }
            }
        }
    }

    fn line(&mut self, a: [f64; 2], b: [f64; 2], width_px: f64, c: [u8; 3]) {
        let (ax, ay) = self.px(a);
        let (bx, by) = self.px(b);
        let n = ((bx - ax).abs().max((by - ay).abs()).ceil() as usize).max(1);
        let r = (width_px / 2.0).max(0.5);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (ax + t * (bx - ax), ay + t * (by - ay));
            let ri = r.ceil() as i64;
            for dy in -ri..=ri {
                for dx in -ri..=ri {
                    if ((dx * dx + dy * dy) as f64) <= r * r {
                        self.put(x.round() as i64 + dx, y.round() as i64 + dy, c);
                    }
                }
            }
        }
    }

    /// A five-pointed star with a dark rim.
    fn star(&mut self, p: [f64; 2], radius_px: f64, fill: [u8; 3]) {
        let (cx, cy) = self.px(p);
        let pts: Vec<(f64, f64)> = (0..10)
            .map(|k| {
                let a = -std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 5.0;
                let r = if k % 2 == 0 {
                    radius_px
                } else {
                    radius_px * 0.45
                };
                (cx + r * a.cos(), cy + r * a.sin())
            })
            .collect();
        let inside = |x: f64, y: f64, pts: &[(f64, f64)]| {
            let mut c = false;
            let mut j = pts.len() - 1;
            for i in 0..pts.len() {
                let (xi, yi) = pts[i];
                let (xj, yj) = pts[j];
                if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
                    c = !c;
                }
                j = i;
            }
            c
        };
        let r = radius_px.ceil() as i64 + 2;
        let big: Vec<(f64, f64)> = pts
            .iter()
            .map(|&(x, y)| (cx + (x - cx) * 1.3 + 0.0, cy + (y - cy) * 1.3))
            .collect();
        for dy in -r - 1..=r + 1 {
            for dx in -r - 1..=r + 1 {
                let (x, y) = (cx + dx as f64, cy + dy as f64);
                if inside(x, y, &pts) {
                    self.put(x.round() as i64, y.round() as i64, fill);
                } else if inside(x, y, &big) {
                    self.put(x.round() as i64, y.round() as i64, [60, 40, 0]);
                }
            }
        }
    }
}

fn lighten(c: [u8; 3], k: f64) -> [u8; 3] {
    c.map(|x| (x as f64 + (255.0 - x as f64) * k) as u8)
}

fn darken(c: [u8; 3], k: f64) -> [u8; 3] {
    c.map(|x| (x as f64 * (1.0 - k)) as u8)
}

/// The top-down map: rooms, furniture, walls, reachable positions (dots), targets (stars),
/// and an optional path (blue line, green start, red end, gold goal).
pub fn map_image(scene: &Scene, overlay: Option<&PathOverlay>) -> RgbImage {
    let meta = &scene.meta;
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut grow = |p: [f64; 2]| {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    };
    meta.objects.iter().for_each(|o| {
        grow(o.min);
        grow(o.max)
    });
    meta.views.iter().for_each(|v| grow(v.position));
    let margin = 0.5;
    let (w_m, h_m) = (hi[0] - lo[0] + 2.0 * margin, hi[1] - lo[1] + 2.0 * margin);
    let scale = (1200.0 / w_m.max(h_m)).clamp(10.0, 60.0);
    let img = RgbImage::from_pixel(
        (w_m * scale).ceil() as u32,
        (h_m * scale).ceil() as u32,
        Rgb([250, 250, 248]),
    );
    let mut cv = Canvas {
        img,
        origin: [lo[0] - margin, lo[1] - margin],
        top: hi[1] + margin,
        scale,
    };
    for room in &meta.rooms {
        cv.fill_rect(
            &Rect::new(room.min, room.max),
            lighten(room.floor_color, 0.6),
        );
    }
    let walls_last = |o: &&crate::scene::Object| o.class == "wall";
    let (walls, furniture): (Vec<_>, Vec<_>) = meta.objects.iter().partition(walls_last);
    let mut furniture = furniture;
    furniture.sort_by(|a, b| a.top_m.total_cmp(&b.top_m));
    for o in furniture {
        let r = Rect::new(o.min, o.max);
        let class = scene.class_id(&o.class).unwrap_or(0);
        cv.fill_rect(&r, lighten(class_color(class), 0.15));
        cv.outline_rect(&r, darken(class_color(class), 0.5));
    }
    for o in walls {
        cv.fill_rect(&Rect::new(o.min, o.max), [45, 45, 50]);
    }
    let mut seen = std::collections::HashSet::new();
    for v in &meta.views {
        if seen.insert((v.position[0].to_bits(), v.position[1].to_bits())) {
            cv.disc(v.position, (scale * 0.05).max(1.2), [110, 110, 120]);
        }
    }
    if let Some(ov) = overlay {
        for pair in ov.points.windows(2) {
            cv.line(pair[0], pair[1], (scale * 0.08).max(2.0), [30, 90, 220]);
        }
        if let Some(s) = ov.start {
            cv.disc(s, scale * 0.15, [30, 170, 60]);
        }
        if let Some(e) = ov.end {
            cv.disc(e, scale * 0.12, [210, 40, 40]);
        }
    }
    for t in &meta.targets {
        let v = scene.view(t.view);
        let yaw = v.yaw_deg.to_radians();
        let tip = [
            v.position[0] + 0.35 * yaw.cos(),
            v.position[1] + 0.35 * yaw.sin(),
        ];
        cv.line(v.position, tip, 2.0, [150, 110, 0]);
        cv.star(v.position, (scale * 0.16).max(5.0), [250, 200, 30]);
    }
    if let Some(g) = overlay.and_then(|o| o.goal) {
        cv.star(g, (scale * 0.26).max(8.0), [255, 140, 0]);
    }
    cv.img
}

/// Colour for a depth value: near is bright, far is dark, no return is dark red.
fn depth_color(mm: u16, max_mm: f64) -> [u8; 3] {
    if mm == 0 {
        return [90, 0, 0];
    }
    // Indoor depths sit in the first half of the range: stretch it for contrast.
    let t = (mm as f64 / (0.6 * max_mm)).clamp(0.0, 1.0);
    let g = (255.0 * (1.0 - t).powf(1.5)) as u8;
    [g, g, g]
}

/// Tiles of an image of `w`×`h` pixels, upscaled by `k`, at (x0, y0).
fn blit(
    dst: &mut RgbImage,
    x0: u32,
    y0: u32,
    w: usize,
    h: usize,
    k: u32,
    pixel: impl Fn(usize) -> [u8; 3],
) {
    for r in 0..h {
        for c in 0..w {
            let color = Rgb(pixel(r * w + c));
            for dy in 0..k {
                for dx in 0..k {
                    dst.put_pixel(x0 + c as u32 * k + dx, y0 + r as u32 * k + dy, color);
                }
            }
        }
    }
}

/// The 4 panorama views of a view side by side: depth on the first row, RGB on the
/// second, the class mask on the third (rows without data are left out).
pub fn views_image(scene: &Scene, view: u32) -> Option<RgbImage> {
    let pano = scene.panorama(view)?;
    let res = scene.observations.resolution;
    let (w, h) = (res.width as usize, res.height as usize);
    let k = (192 / res.width.max(res.height)).max(1);
    let gap = 6;
    let tile_w = w as u32 * k;
    let tile_h = h as u32 * k;
    let rows =
        1 + scene.observations.rgb.is_some() as u32 + scene.observations.class.is_some() as u32;
    let mut img = RgbImage::from_pixel(
        4 * tile_w + 5 * gap,
        rows * tile_h + (rows + 1) * gap,
        Rgb([255, 255, 255]),
    );
    let max_mm = scene.meta.camera.max_depth_m * 1000.0;
    for (i, &v) in pano.iter().enumerate() {
        let x0 = gap + i as u32 * (tile_w + gap);
        let mut y0 = gap;
        let depth = scene.depth(v);
        blit(&mut img, x0, y0, w, h, k, |p| depth_color(depth[p], max_mm));
        y0 += tile_h + gap;
        if let Some(rgb) = scene.rgb(v) {
            blit(&mut img, x0, y0, w, h, k, |p| {
                [rgb[3 * p], rgb[3 * p + 1], rgb[3 * p + 2]]
            });
            y0 += tile_h + gap;
        }
        if let Some(class) = scene.class_mask(v) {
            blit(&mut img, x0, y0, w, h, k, |p| class_color(class[p]));
        }
    }
    Some(img)
}

/// One view's front image as a picture: RGB when the scene has it, else depth.
pub fn view_image(scene: &Scene, view: u32, scale: u32) -> RgbImage {
    let res = scene.observations.resolution;
    let (w, h) = (res.width as usize, res.height as usize);
    let k = scale.max(1);
    let mut img = RgbImage::new(w as u32 * k, h as u32 * k);
    match scene.rgb(view) {
        Some(rgb) => blit(&mut img, 0, 0, w, h, k, |p| {
            [rgb[3 * p], rgb[3 * p + 1], rgb[3 * p + 2]]
        }),
        None => {
            let depth = scene.depth(view);
            let max_mm = scene.meta.camera.max_depth_m * 1000.0;
            blit(&mut img, 0, 0, w, h, k, |p| depth_color(depth[p], max_mm))
        }
    }
    img
}

/// Pictures side by side on a white background, top-aligned, `gap` pixels apart.
pub fn side_by_side(images: &[RgbImage], gap: u32) -> RgbImage {
    arrange(images, gap, true)
}

/// Pictures stacked vertically, left-aligned.
pub fn stacked(images: &[RgbImage], gap: u32) -> RgbImage {
    arrange(images, gap, false)
}

fn arrange(images: &[RgbImage], gap: u32, horizontal: bool) -> RgbImage {
    let along = |i: &RgbImage| if horizontal { i.width() } else { i.height() };
    let across = |i: &RgbImage| if horizontal { i.height() } else { i.width() };
    let length = images.iter().map(along).sum::<u32>() + gap * (images.len() as u32 + 1);
    let breadth = images.iter().map(across).max().unwrap_or(0) + 2 * gap;
    let (w, h) = if horizontal {
        (length, breadth)
    } else {
        (breadth, length)
    };
    let mut out = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let mut at = gap;
    for img in images {
        let (x, y) = if horizontal { (at, gap) } else { (gap, at) };
        image::imageops::replace(&mut out, img, x as i64, y as i64);
        at += along(img) + gap;
    }
    out
}
