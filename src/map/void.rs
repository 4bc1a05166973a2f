//! Pixels that a recording with masks shows empty: no depth came back and no instance is there. Beyond
//! the table of a tabletop scan the sensor sees nothing within its range, so rays that pass over an
//! object's top return no depth; without this, a fitted bottle could grow above its real top wherever the
//! camera saw nothing behind it (measured on our development set: a bottle 2.7 cm too tall with every
//! rendered pixel in "unknown" depth). A mask says the object is not at such a pixel, and nothing
//! measured stands in front of it, so the fit's free-space term may treat the whole ray as free.

use crate::io::{DepthImage, LabelImage};

/// Pixels within this of any instance's mask (Chebyshev distance, pixels) stay unknown: sensors drop
/// depth along object edges (mixed pixels, the projector's shadow), and masks are a pixel or two off.
pub const VOID_CLEARANCE_PX: usize = 3;

/// Which pixels of a frame are void: no valid depth, label 0 (no instance), and no labelled pixel within
/// `clearance` pixels. `labels` must be the frame's recorded masks (a detector's masks come from the
/// depth itself and know nothing about pixels without depth). Row-major, `width × height`.
pub fn void_pixels(depth: &DepthImage, labels: &LabelImage, clearance: usize) -> Vec<bool> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    if labels.width != depth.width || labels.height != depth.height {
        return vec![false; w * h];
    }
    let labelled: Vec<bool> = labels.data.iter().map(|&l| l != 0).collect();
    let rows = dilate_lines(&labelled, h, w, |y, x| y * w + x, clearance);
    let near = dilate_lines(&rows, w, h, |x, y| y * w + x, clearance);
    depth
        .data
        .iter()
        .zip(&labels.data)
        .zip(&near)
        .map(|((&d, &l), &n)| !(d > 0.0 && d.is_finite()) && l == 0 && !n)
        .collect()
}

/// `mask` dilated by `r` along one axis: `lines` lines of `len` pixels, pixel `k` of line `l` at
/// `at(l, k)`; a pixel is set when any within `r` of it on its line is (a running count of the window).
fn dilate_lines(
    mask: &[bool],
    lines: usize,
    len: usize,
    at: impl Fn(usize, usize) -> usize,
    r: usize,
) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for l in 0..lines {
        let mut count = (0..r.min(len)).filter(|&k| mask[at(l, k)]).count();
        for k in 0..len {
            if k + r < len && mask[at(l, k + r)] {
                count += 1;
            }
            if k > r && mask[at(l, k - r - 1)] {
                count -= 1;
            }
            out[at(l, k)] = count > 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn void_is_missing_depth_away_from_every_mask() {
        let (w, h) = (12u32, 5u32);
        let mut depth = DepthImage::zeros(w, h);
        let mut labels = LabelImage {
            width: w,
            height: h,
            data: vec![0; (w * h) as usize],
        };
        // An instance at column 2 of row 2; a measured pixel at column 10 of row 0.
        labels.data[2 * w as usize + 2] = 7;
        depth.data[10] = 1.5;
        let void = void_pixels(&depth, &labels, 3);
        let at = |x: usize, y: usize| void[y * w as usize + x];
        assert!(!at(2, 2), "the instance itself");
        assert!(
            !at(5, 2) && !at(2, 0) && !at(5, 4),
            "within 3 pixels of the mask"
        );
        assert!(at(6, 2) && at(11, 4), "missing depth away from the mask");
        assert!(!at(10, 0), "a measured pixel is not void");
    }

    #[test]
    fn labels_of_another_size_mark_nothing() {
        let depth = DepthImage::zeros(4, 4);
        let labels = LabelImage {
            width: 2,
            height: 2,
            data: vec![0; 4],
        };
        assert!(void_pixels(&depth, &labels, 1).iter().all(|v| !v));
    }
}
