//! The light form of a published grid for a client that asked for it (`protocol::map_detail`):
//! the float32 fields of a `foxglove.Grid` as uint8 fractions, optionally in cells `factor`
//! times as large on each side, each the least value of its block. The grid's corner, frame
//! and field names stay; only the encoding and the cell size change, so a client that reads
//! a field's numeric type reads either form.

use std::sync::Mutex;

use bytes::Bytes;
use prost::Message as _;
use protocol::map_detail::{MapDetail, U8_FULL_SCALE};

use super::fg;
use crate::sinks::Reencode;
use fg::packed_element_field::NumericType;

/// A published grid with its light forms, made on the first client's demand and kept for the
/// others (the message's `variants`).
#[derive(Debug)]
pub struct GridVariants {
    published: Bytes,
    /// The cell factor of the `low` form (1 for a grid whose cells are already large).
    low_factor: u32,
    cache: Mutex<[Option<Option<Bytes>>; 2]>,
}

impl GridVariants {
    /// Wraps a published grid payload.
    pub fn new(published: Bytes, low_factor: u32) -> Self {
        Self {
            published,
            low_factor,
            cache: Mutex::new([None, None]),
        }
    }
}

impl Reencode for GridVariants {
    fn at_quality(&self, _quality: u8) -> Bytes {
        self.published.clone()
    }

    fn at_detail(&self, detail: MapDetail) -> Option<Bytes> {
        let (slot, factor) = match detail {
            MapDetail::Full => return None,
            MapDetail::Compact => (0, 1),
            MapDetail::Low => (1, self.low_factor),
        };
        if let Ok(c) = self.cache.lock()
            && let Some(b) = &c[slot]
        {
            return b.clone();
        }
        let b = compact_grid(&self.published, factor);
        if let Ok(mut c) = self.cache.lock() {
            c[slot] = Some(b.clone());
        }
        b
    }
}

/// A value in [0, 1] as its uint8 level (clamped; a NaN is 0).
pub fn to_level(v: f32) -> u8 {
    // The cast saturates, and takes a NaN to 0.
    (v.clamp(0.0, 1.0) * U8_FULL_SCALE + 0.5) as u8
}

/// The light form of a `foxglove.Grid` payload, or None when it is not a grid of float32
/// fields (it is then sent as published).
pub fn compact_grid(payload: &[u8], factor: u32) -> Option<Bytes> {
    let g = fg::Grid::decode(payload).ok()?;
    let factor = factor.max(1) as usize;
    let (nx, cell, row) = (
        g.column_count as usize,
        g.cell_stride as usize,
        g.row_stride as usize,
    );
    if nx == 0 || cell == 0 || row < nx * cell || g.fields.is_empty() {
        return None;
    }
    let float32 = NumericType::Float32 as i32;
    if g.fields
        .iter()
        .any(|f| f.r#type != float32 || f.offset as usize + 4 > cell)
    {
        return None;
    }
    let ny = g.data.len() / row;
    let (mx, my) = (nx.div_ceil(factor), ny.div_ceil(factor));
    let k = g.fields.len();
    let value = |x: usize, y: usize, f: &fg::PackedElementField| {
        let at = y * row + x * cell + f.offset as usize;
        let b: [u8; 4] = g.data[at..at + 4].try_into().unwrap_or([0; 4]);
        let v = f32::from_le_bytes(b);
        if v.is_nan() { 0.0 } else { v }
    };
    let mut data = Vec::with_capacity(mx * my * k);
    for by in 0..my {
        for bx in 0..mx {
            for f in &g.fields {
                let mut least = f32::INFINITY;
                for y in by * factor..((by + 1) * factor).min(ny) {
                    for x in bx * factor..((bx + 1) * factor).min(nx) {
                        least = least.min(value(x, y, f));
                    }
                }
                data.push(to_level(least));
            }
        }
    }
    let scale = factor as f64;
    let out = fg::Grid {
        column_count: mx as u32,
        cell_size: g.cell_size.map(|c| fg::Vector2 {
            x: c.x * scale,
            y: c.y * scale,
        }),
        row_stride: (mx * k) as u32,
        cell_stride: k as u32,
        fields: g
            .fields
            .iter()
            .enumerate()
            .map(|(i, f)| fg::PackedElementField {
                name: f.name.clone(),
                offset: i as u32,
                r#type: NumericType::Uint8 as i32,
            })
            .collect(),
        data: Bytes::from(data),
        ..g
    };
    Some(super::encode_proto(&out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(nx: usize, ny: usize, fields: &[(&str, Vec<f32>)]) -> Vec<u8> {
        let axis = |n: usize| nav::map::GridSpec {
            min_m: 0.0,
            max_m: n as f64 * 0.1,
            cell_m: 0.1,
        };
        let bev = nav::map::BevGrid {
            x: axis(nx),
            y: axis(ny),
        };
        let named: Vec<(&str, &[f32])> = fields.iter().map(|(n, v)| (*n, v.as_slice())).collect();
        let g =
            super::super::float_grid(7, "world", super::super::pose(1.0, 2.0, 0.5), &bev, &named);
        super::super::encode_proto(&g).to_vec()
    }

    #[test]
    fn fields_become_levels_and_larger_cells_keep_the_least() {
        // 3 × 2 cells: mu rises along x, nu is flat; one NaN and one value above 1.
        let mu = vec![0.0, 0.5, 1.0, f32::NAN, 0.25, 7.0];
        let nu = vec![0.8; 6];
        let full = grid(3, 2, &[("mu", mu), ("nu", nu)]);
        let c = fg::Grid::decode(compact_grid(&full, 1).expect("compact")).expect("decodes");
        assert_eq!((c.column_count, c.cell_stride, c.row_stride), (3, 2, 6));
        assert!(
            c.fields
                .iter()
                .all(|f| f.r#type == NumericType::Uint8 as i32)
        );
        assert_eq!(c.fields[1].name, "nu");
        let mu_levels: Vec<u8> = c.data.iter().step_by(2).copied().collect();
        assert_eq!(mu_levels, vec![0, 128, 255, 0, 64, 255]);
        assert_eq!(c.data[1], 204);
        // The corner and frame stay.
        let want = fg::Grid::decode(full.as_slice()).unwrap();
        assert_eq!(
            (c.pose, c.frame_id.as_str(), c.timestamp),
            (want.pose, "world", want.timestamp)
        );
        // Cells twice as large: 2 × 1, each the least of its block (a ragged edge block too).
        let l = fg::Grid::decode(compact_grid(&full, 2).expect("low")).expect("decodes");
        assert_eq!((l.column_count, l.data.len()), (2, 4));
        assert_eq!(l.cell_size.map(|s| (s.x, s.y)), Some((0.2, 0.2)));
        assert_eq!(l.data[0], 0, "the NaN (no data) is the least");
        assert_eq!(l.data[2], 255, "the edge block holds 1.0 and 7.0");
    }

    #[test]
    fn what_is_not_a_float_grid_is_left_alone() {
        assert!(compact_grid(b"not a grid", 1).is_none());
        let c = compact_grid(&grid(2, 2, &[("mu", vec![0.5; 4])]), 1).unwrap();
        // Already compact: its fields are uint8, so it is not converted again.
        assert!(compact_grid(&c, 1).is_none());
    }
}
