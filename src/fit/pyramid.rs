//! Coarse views for the early iterations of a fit: every `stride`-th pixel of a view's depth, free-space
//! depth and camera, so that the losses keep their meaning (they are means over pixels) at a fraction of
//! the rays.

use super::optimize::FitView;
use crate::geometry::PinholeCamera;
use crate::io::DepthImage;

/// Row and column offset of the kept pixel inside each `stride × stride` block: the block's centre,
/// rounded down, so that a coarse pixel samples the middle of what it stands for.
fn block_offset(stride: usize) -> usize {
    (stride - 1) / 2
}

/// Pixels of a side of `side` pixels kept by `stride` from `offset`.
fn kept(side: u32, stride: usize, offset: usize) -> u32 {
    let (side, stride, offset) = (side as usize, stride, offset);
    if side <= offset {
        return 0;
    }
    ((side - 1 - offset) / stride + 1) as u32
}

/// The camera that sees, at coarse pixel (u', v'), what `camera` sees at pixel
/// (`stride`·u' + offset, `stride`·v' + offset): the same rays exactly, pixel centres at integers.
fn subsampled_camera(camera: &PinholeCamera, stride: usize) -> PinholeCamera {
    let s = stride as f64;
    let o = block_offset(stride) as f64;
    PinholeCamera {
        width: kept(camera.width, stride, block_offset(stride)),
        height: kept(camera.height, stride, block_offset(stride)),
        fx: camera.fx / s,
        fy: camera.fy / s,
        cx: (camera.cx - o) / s,
        cy: (camera.cy - o) / s,
    }
}

/// Every `stride`-th pixel of `depth` in each direction, from the block offset.
fn subsampled_depth(depth: &DepthImage, stride: usize) -> DepthImage {
    let o = block_offset(stride);
    let (w, h) = (kept(depth.width, stride, o), kept(depth.height, stride, o));
    let mut data = Vec::with_capacity(w as usize * h as usize);
    for v in 0..h as usize {
        let row = (v * stride + o) * depth.width as usize;
        data.extend((0..w as usize).map(|u| depth.data[row + u * stride + o]));
    }
    DepthImage {
        width: w,
        height: h,
        data,
    }
}

/// `view` at 1/`stride` of its resolution in each direction (stride 1: a copy). The coarse view's rays are a
/// subset of the original's, its observed points the back-projections of the kept pixels, and its
/// free-space depth subsampled alike, so every loss is the same mean over fewer pixels.
pub fn subsample_view(view: &FitView, stride: usize) -> FitView {
    if stride <= 1 {
        return view.clone();
    }
    let camera = subsampled_camera(&view.camera, stride);
    let depth = subsampled_depth(&view.depth, stride);
    let points = crate::io::backproject_depth(&camera, &depth, |_, _| true);
    FitView {
        camera,
        camera_from_world: view.camera_from_world,
        depth,
        points,
        free_space: view
            .free_space
            .as_ref()
            .map(|f| subsampled_depth(f, stride)),
    }
}

/// [`subsample_view`] of every view.
pub fn subsample_views(views: &[FitView], stride: usize) -> Vec<FitView> {
    views.iter().map(|v| subsample_view(v, stride)).collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use nalgebra::Isometry3;

    fn camera() -> PinholeCamera {
        PinholeCamera {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 520.0,
            cx: 319.5,
            cy: 239.5,
        }
    }

    #[test]
    fn coarse_pixels_see_along_the_rays_of_the_pixels_they_keep() {
        let cam = camera();
        for stride in [2, 3, 4] {
            let coarse = subsampled_camera(&cam, stride);
            let o = block_offset(stride) as f64;
            for (u, v) in [
                (0.0, 0.0),
                (17.0, 5.0),
                (f64::from(coarse.width) - 1.0, 3.0),
            ] {
                let fine = cam.ray(stride as f64 * u + o, stride as f64 * v + o);
                let c = coarse.ray(u, v);
                assert!((fine - c).norm() < 1e-12, "stride {stride} at ({u}, {v})");
            }
            // Every kept pixel lies inside the original image, and one more would not.
            let last = stride * (coarse.width as usize - 1) + block_offset(stride);
            assert!(last < cam.width as usize && last + stride >= cam.width as usize);
            assert!(coarse.validate().is_ok(), "stride {stride}: {coarse:?}");
        }
    }

    #[test]
    fn a_coarse_view_keeps_the_points_of_its_pixels() {
        let cam = camera();
        let mut depth = DepthImage::zeros(cam.width, cam.height);
        // A square patch at 0.5 m, 40 × 40 pixels.
        for v in 200..240 {
            for u in 300..340 {
                depth.data[(v * cam.width + u) as usize] = 0.5 + 0.001 * (u - 300) as f32;
            }
        }
        let mut free = DepthImage::zeros(cam.width, cam.height);
        free.data[(201 * cam.width + 301) as usize] = 2.0;
        let view = FitView::new(cam, &Isometry3::identity(), depth).with_free_space(free);
        let coarse = subsample_view(&view, 4);
        assert_eq!((coarse.camera.width, coarse.camera.height), (160, 120));
        assert_eq!(coarse.points.len(), 100);
        // Each coarse point is one of the original points (same pixel, same depth, same camera ray).
        for p in &coarse.points {
            let near = view
                .points
                .iter()
                .map(|q| (q - p).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(near < 1e-12, "{p:?}");
        }
        let free = coarse.free_space.as_ref().expect("free space kept");
        assert_eq!(free.data.iter().filter(|d| **d > 0.0).count(), 1);
        assert_eq!(free.get(75, 50), 2.0);
        let same = subsample_view(&view, 1);
        assert_eq!(same.points, view.points);
    }
}
