//! What one image column sees: the prisms its horizontal ray enters (a walk through the
//! floor plan's grid, then a slab test per prism), and from them the nearest surface of
//! every row.

use super::{Prism, RenderScratch, Surface, World};

/// One prism a column's ray passes through, as depth interval.
#[derive(Debug, Clone, Copy)]
pub(super) struct Span {
    pub s_in: f32,
    pub s_out: f32,
    pub prism: u32,
    pub axis: u8,
    pub sign: i8,
}

impl World {
    /// Collects, sorted by entry depth, every prism the column ray (origin `o`, horizontal
    /// direction `d` scaled so that the parameter is z-depth) enters before it is fully
    /// occluded or leaves the range. It is one grid walk (Amanatides and Woo's traversal),
    /// kept whole: its cell, step and crossing distances along both axes change together
    /// at every cell, and split into pieces they would be passed through each call.
    pub(super) fn column_spans(
        &self,
        o: [f32; 2],
        d: [f32; 2],
        max_s: f32,
        scratch: &mut RenderScratch,
    ) {
        scratch.spans.clear();
        scratch.counter = scratch.counter.wrapping_add(1);
        if scratch.counter == 0 {
            scratch.stamp.iter_mut().for_each(|s| *s = 0);
            scratch.counter = 1;
        }
        let stamp_id = scratch.counter;
        let cell = self.cell;
        let gx = (o[0] - self.grid_origin[0]) / cell;
        let gy = (o[1] - self.grid_origin[1]) / cell;
        let mut ix = gx.floor() as i64;
        let mut iy = gy.floor() as i64;
        let step_x: i64 = if d[0] >= 0.0 { 1 } else { -1 };
        let step_y: i64 = if d[1] >= 0.0 { 1 } else { -1 };
        let inv = |x: f32| {
            if x.abs() > 1e-12 {
                1.0 / x.abs()
            } else {
                f32::INFINITY
            }
        };
        let t_delta_x = cell * inv(d[0]);
        let t_delta_y = cell * inv(d[1]);
        let frac_x = if step_x > 0 {
            ix as f32 + 1.0 - gx
        } else {
            gx - ix as f32
        };
        let frac_y = if step_y > 0 {
            iy as f32 + 1.0 - gy
        } else {
            gy - iy as f32
        };
        let mut t_max_x = frac_x * t_delta_x;
        let mut t_max_y = frac_y * t_delta_y;
        let mut t_cell_entry = 0.0f32;
        let mut occluded_at = f32::INFINITY;
        loop {
            if ix < 0
                || iy < 0
                || ix as usize >= self.grid_size[0]
                || iy as usize >= self.grid_size[1]
            {
                break;
            }
            if t_cell_entry > occluded_at || t_cell_entry > max_s {
                break;
            }
            for &pi in &self.cells[iy as usize * self.grid_size[0] + ix as usize] {
                let slot = &mut scratch.stamp[pi as usize];
                if *slot == stamp_id {
                    continue;
                }
                *slot = stamp_id;
                let p = &self.prisms[pi as usize];
                if let Some(span) = slab(o, d, p, pi) {
                    if p.occludes_column {
                        occluded_at = occluded_at.min(span.s_in);
                    }
                    scratch.spans.push(span);
                }
            }
            if t_max_x < t_max_y {
                t_cell_entry = t_max_x;
                t_max_x += t_delta_x;
                ix += step_x;
            } else {
                t_cell_entry = t_max_y;
                t_max_y += t_delta_y;
                iy += step_y;
            }
        }
        scratch.spans.retain(|s| s.s_in <= occluded_at);
        scratch
            .spans
            .sort_unstable_by(|a, b| a.s_in.total_cmp(&b.s_in));
    }

    /// For each row of the column whose spans `scratch` holds, the nearest surface and its
    /// z-depth, starting from the floor or ceiling (`base_s`, `base_surface`). Every span
    /// touches a contiguous band of rows (its front face, its top seen from above, its
    /// bottom seen from below); only those rows are tested, each with the exact per-pixel
    /// predicate, and the nearest surface wins.
    pub(super) fn nearest_in_column(
        &self,
        row_v: &[f32],
        fy: f32,
        base_s: &[f32],
        base_surface: &[Surface],
        scratch: &mut RenderScratch,
    ) {
        let h = row_v.len();
        let cam_h = self.camera.height_m as f32;
        let last_row = (h - 1) as f32;
        let RenderScratch {
            spans,
            best,
            surface: surf,
            ..
        } = &mut *scratch;
        best.copy_from_slice(base_s);
        surf.copy_from_slice(base_surface);
        // Truncating casts instead of floor/ceil (library calls without SSE4.1); the
        // margin of two rows covers the rounding and the exact test decides.
        let rows = |v_lo: f32, v_hi: f32| {
            let a = (h as f32 / 2.0 - 0.5 - v_hi * fy) - 2.0;
            let b = (h as f32 / 2.0 - 0.5 - v_lo * fy) + 2.0;
            a.clamp(0.0, last_row) as usize..=b.clamp(0.0, last_row) as usize
        };
        for span in spans.iter() {
            let p = &self.prisms[span.prism as usize];
            let s_in = span.s_in;
            for r in rows((p.bottom - cam_h) / s_in, (p.top - cam_h) / s_in) {
                let z = cam_h + s_in * row_v[r];
                if z >= p.bottom && z <= p.top && s_in < best[r] {
                    best[r] = s_in;
                    surf[r] = Surface::Side {
                        prism: span.prism,
                        axis: span.axis,
                        sign: span.sign,
                    };
                }
            }
            // A horizontal face at height `k` above the camera, seen by the rows whose ray
            // slopes toward it (`upward`: the bottom face, above the camera).
            let mut cap = |k: f32, upward: bool, hit: Surface| {
                let (v_lo, v_hi) = if upward {
                    (k / span.s_out, k / s_in)
                } else {
                    (k / s_in, k / span.s_out)
                };
                for r in rows(v_lo, v_hi) {
                    let v = row_v[r];
                    let s = k / v;
                    let faces_it = if upward { v > 0.0 } else { v < 0.0 };
                    if faces_it && s >= s_in && s <= span.s_out && s < best[r] {
                        best[r] = s;
                        surf[r] = hit;
                    }
                }
            };
            if p.top < cam_h {
                cap(p.top - cam_h, false, Surface::Top { prism: span.prism });
            }
            if p.bottom > cam_h {
                cap(
                    p.bottom - cam_h,
                    true,
                    Surface::Bottom { prism: span.prism },
                );
            }
        }
    }
}

/// Ray–rectangle slab test in the floor plane; the parameter is z-depth.
#[inline]
fn slab(o: [f32; 2], d: [f32; 2], p: &Prism, index: u32) -> Option<Span> {
    let mut s_in = f32::NEG_INFINITY;
    let mut s_out = f32::INFINITY;
    let mut axis = 0u8;
    let mut sign = 0i8;
    for a in 0..2 {
        if d[a].abs() < 1e-12 {
            if o[a] < p.min[a] || o[a] > p.max[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (t0, t1) = ((p.min[a] - o[a]) * inv, (p.max[a] - o[a]) * inv);
        let (near, far, near_sign) = if t0 < t1 { (t0, t1, -1) } else { (t1, t0, 1) };
        if near > s_in {
            s_in = near;
            axis = a as u8;
            sign = near_sign;
        }
        s_out = s_out.min(far);
    }
    if s_in > s_out || s_out <= 0.0 {
        return None;
    }
    Some(Span {
        // Never exactly 0: row bands divide by it.
        s_in: s_in.max(1e-4),
        s_out,
        prism: index,
        axis,
        sign,
    })
}
