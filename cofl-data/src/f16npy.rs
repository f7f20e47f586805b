//! `.npy` files of `float16` (numpy's `<f2`), for the optional cache of annotated flow fields
//! (`numpy.load` reads them directly; half the bytes of `float32`).

use std::path::Path;

use half::f16;
use ndarray::Array3;

use crate::error::{Result, format_err, io_err};

/// Encode an `[H, W, C]` array as a float16 `.npy` file image.
pub fn encode(a: &Array3<f32>) -> Vec<u8> {
    let (h, w, c) = a.dim();
    let mut header =
        format!("{{'descr': '<f2', 'fortran_order': False, 'shape': ({h}, {w}, {c}), }}");
    // magic (6) + version (2) + header length (2) + header, padded so the data starts at a
    // multiple of 64, ending in a newline.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 2 * a.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for &v in a.iter() {
        out.extend_from_slice(&f16::from_f32(v).to_bits().to_le_bytes());
    }
    out
}

/// Read a float16 `[H, W, C]` `.npy` written by [`encode`] (or numpy, C order) as `f32`.
pub fn read(path: &Path) -> Result<Array3<f32>> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let bad = |r: &str| format_err(path, format!("not a float16 [H, W, C] .npy file: {r}"));
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" || bytes[6] != 1 {
        return Err(bad("bad magic or version"));
    }
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(
        bytes
            .get(10..10 + hlen)
            .ok_or_else(|| bad("short header"))?,
    )
    .map_err(|_| bad("header is not text"))?;
    if !header.contains("'descr': '<f2'") || !header.contains("'fortran_order': False") {
        return Err(bad("dtype is not <f2 in C order"));
    }
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("no shape"))?;
    let dims: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad("shape is not integers")))
        .collect::<Result<_>>()?;
    let [h, w, c] = dims[..] else {
        return Err(bad("shape is not 3-D"));
    };
    let data = &bytes[10 + hlen..];
    if data.len() != 2 * h * w * c {
        return Err(bad("data length does not match the shape"));
    }
    let values: Vec<f32> = data
        .chunks_exact(2)
        .map(|b| f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32())
        .collect();
    Array3::from_shape_vec((h, w, c), values).map_err(|e| bad(&e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_at_half_precision() {
        let a = Array3::from_shape_fn((3, 5, 2), |(r, c, k)| {
            (r as f32 - c as f32) * 0.37 + k as f32
        });
        let bytes = encode(&a);
        assert_eq!(
            (bytes.len() - 2 * a.len()) % 64,
            0,
            "data is 64-byte aligned"
        );
        let dir = std::env::temp_dir().join(format!("cofl-f16-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.npy");
        std::fs::write(&p, &bytes).unwrap();
        let b = read(&p).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 2e-3 * x.abs().max(1.0), "{x} vs {y}");
        }
        std::fs::write(&p, b"nonsense").unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("a.npy"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
