//! Per-frame detections: from the recording's instance masks when it has them, else from the embedded
//! default detector — a support plane fitted by RANSAC to the back-projected depth and Euclidean clusters of
//! the points above it (kd-tree) that stand on it by their base and do not continue below it, each cluster
//! a detection without a category.

pub mod cluster;
pub mod plane;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Point3, Vector3};

use crate::io::{Frame, LabelImage};
pub use plane::{Plane, RansacSettings, ransac_plane};

/// One detected object instance in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Its value in the frame's label image.
    pub label: u16,
    /// Category, if known (from the recording, or `--category`).
    pub category: Option<String>,
    /// Confidence in [0, 1].
    pub score: f32,
    /// Mask pixels with valid depth.
    pub pixels: usize,
    /// The recording's identity of the object across frames, if it has one (see
    /// [`crate::io::Instance::track_id`]).
    pub track_id: Option<u64>,
}

/// The detections of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameDetections {
    /// Index of the frame in its sequence.
    pub frame: usize,
    /// Instance labels per pixel (0 = none).
    pub labels: LabelImage,
    /// Detections, one per label.
    pub detections: Vec<Detection>,
    /// The support plane in the camera frame (OpenCV, metres; normal toward the camera), when the embedded
    /// detector found one.
    pub support_plane: Option<Plane>,
}

/// Errors of the embedded detector.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SegmentError {
    /// Too little valid depth.
    #[error("frame {frame}: only {valid} valid depth pixels, too few to find a support plane")]
    TooLittleDepth {
        /// Frame index.
        frame: usize,
        /// Valid pixels.
        valid: usize,
    },
    /// No plane with enough inliers.
    #[error(
        "frame {frame}: no support plane found ({inliers} of {points} points on the best plane, at least {min_fraction:.0} % needed)"
    )]
    NoPlane {
        /// Frame index.
        frame: usize,
        /// Inliers of the best plane.
        inliers: usize,
        /// Points tried.
        points: usize,
        /// Required fraction, percent.
        min_fraction: f64,
    },
}

/// Settings of the embedded detector (metres unless noted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorSettings {
    /// Pixel stride for the point cloud (speed).
    pub stride: u32,
    /// RANSAC settings.
    pub ransac: RansacSettings,
    /// Smallest fraction of points on the support plane.
    pub min_plane_fraction: f64,
    /// Points lower than this above the plane belong to it.
    pub min_height: f64,
    /// Points higher than this above the plane are background (walls, people).
    pub max_height: f64,
    /// A point stands over the visible support when a plane inlier lies within this distance of its foot;
    /// a cluster's base must mostly stand so (its higher points may lean over support it hides).
    pub support_margin: f64,
    /// Neighbour distance of Euclidean clustering.
    pub cluster_radius: f64,
    /// Smallest cluster (strided points).
    pub min_cluster_points: usize,
    /// Largest cluster extent (its estimated diameter); larger clusters are not objects, and steep planar
    /// pieces larger than this are walls.
    pub max_extent: f64,
    /// A cluster's lowest point must lie within this height of the support plane (it stands on it), m.
    pub max_base_height: f64,
    /// Depth beyond this is ignored, metres (farther than the fitting's 2 m far field: a table is often
    /// seen from farther away than its objects are fitted from).
    pub far_field: f64,
    /// Planes tried (sequential RANSAC); the one with the most object points standing on it wins.
    pub max_planes: usize,
    /// Expected up direction in the camera frame, if known (e.g. from a z-up world); planes more than
    /// [`MAX_PLANE_TILT_DEG`] off it are rejected.
    pub up_hint: Option<Vector3<f64>>,
}

/// Planes whose normals make a larger angle than 45° with the support's are walls (|cos| below this).
const WALL_COS: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Largest angle between the support plane's normal and the up hint, degrees.
pub const MAX_PLANE_TILT_DEG: f64 = 45.0;

impl Default for DetectorSettings {
    fn default() -> Self {
        Self {
            stride: 2,
            ransac: RansacSettings::default(),
            min_plane_fraction: 0.04,
            min_height: 0.01,
            max_height: 0.45,
            support_margin: 0.04,
            cluster_radius: 0.015,
            min_cluster_points: 60,
            max_extent: 0.6,
            max_base_height: 0.04,
            far_field: 4.0,
            up_hint: None,
            max_planes: 5,
        }
    }
}

/// The detections of a frame from its recorded instance masks, if it has any.
pub fn from_masks(frame: &Frame) -> Option<FrameDetections> {
    let masks = frame.masks.as_ref()?;
    let mut counts = std::collections::HashMap::new();
    for (&l, &d) in masks.labels.data.iter().zip(&frame.depth.data) {
        if l != 0 && d > 0.0 {
            *counts.entry(l).or_insert(0usize) += 1;
        }
    }
    let detections = masks
        .instances
        .iter()
        .map(|i| Detection {
            label: i.label,
            category: (!i.category.is_empty()).then(|| i.category.clone()),
            score: i.score,
            pixels: counts.get(&i.label).copied().unwrap_or(0),
            track_id: i.track_id,
        })
        .collect();
    Some(FrameDetections {
        frame: frame.index,
        labels: masks.labels.clone(),
        detections,
        support_plane: None,
    })
}

/// Clusters (indices into `points`) of the points in the height band above `plane` (normal toward the
/// camera), off the walls, that are object-sized, stand on the plane by their base and do not pass through
/// it.
fn objects_on(
    plane: &Plane,
    points: &[Point3<f64>],
    walls: &[Plane],
    settings: &DetectorSettings,
) -> Vec<Vec<usize>> {
    let support: Vec<[f64; 3]> = points
        .iter()
        .filter(|p| plane.distance(p).abs() < settings.ransac.inlier_distance)
        .map(|p| [p.x, p.y, p.z])
        .collect();
    if support.is_empty() {
        return Vec::new();
    }
    let support_tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&support);
    let margin2 = settings.support_margin * settings.support_margin;
    let mut above = Vec::new();
    let mut index = Vec::new();
    let mut supported = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let height = plane.distance(p);
        if height < settings.min_height || height > settings.max_height {
            continue;
        }
        let foot = p - plane.normal * height;
        above.push(*p);
        index.push(i);
        supported.push(
            support_tree
                .nearest_one::<SquaredEuclidean>(&[foot.x, foot.y, foot.z])
                .distance
                <= margin2,
        );
    }
    let on_wall = wall_points(&above, walls, settings);
    let keep: Vec<usize> = (0..above.len()).filter(|&k| !on_wall[k]).collect();
    let above: Vec<Point3<f64>> = keep.iter().map(|&k| above[k]).collect();
    let index: Vec<usize> = keep.iter().map(|&k| index[k]).collect();
    let supported: Vec<bool> = keep.iter().map(|&k| supported[k]).collect();
    let below: Vec<[f64; 3]> = points
        .iter()
        .filter(|p| {
            let h = plane.distance(p);
            h < -settings.ransac.inlier_distance && h > -PASS_THROUGH_RADIUS_M
        })
        .map(|p| [p.x, p.y, p.z])
        .collect();
    let below_tree: Option<ImmutableKdTree<f64, 3>> =
        (!below.is_empty()).then(|| ImmutableKdTree::new_from_slice(&below));
    cluster::euclidean_clusters(&above, settings.cluster_radius, settings.min_cluster_points)
        .into_iter()
        .filter(|members| {
            let extent = extent_of(members.iter().map(|&i| &above[i]));
            // Objects stand on the support: a cluster floating above it (a chair's arm over the floor, a
            // window frame) is not one.
            let base = members
                .iter()
                .map(|&i| plane.distance(&above[i]))
                .fold(f64::INFINITY, f64::min);
            extent <= settings.max_extent
                && base <= settings.max_base_height
                && stands_on_support(members, &above, &supported, plane, base)
                && !passes_through(members, &above, below_tree.as_ref(), plane, base)
        })
        .map(|members| members.into_iter().map(|i| index[i]).collect())
        .collect()
}

/// Points within this height of a cluster's lowest point are its base, metres.
const BASE_BAND_M: f64 = 0.02;
/// Smallest fraction of a cluster's base points whose foot lies on the visible support.
const MIN_SUPPORTED_BASE: f64 = 0.5;

/// Whether a cluster stands on the support: most of its base points (within [`BASE_BAND_M`] of its lowest
/// point `base`) have a support inlier near their foot. Only the base is asked, not every point: a
/// laptop's lid leans back over table that the laptop itself hides, and the lid belongs to the laptop all
/// the same. The inliers (within the RANSAC distance of the plane) include the lowest few millimetres of
/// the objects themselves, so a base that comes down to the plane's level passes wherever it is; what this
/// refuses is a base a few centimetres up with no support under it. A structure that crosses the plane's
/// level beside the support is [`passes_through`]'s to refuse.
fn stands_on_support(
    members: &[usize],
    points: &[Point3<f64>],
    supported: &[bool],
    plane: &Plane,
    base: f64,
) -> bool {
    base_share(members, points, plane, base, |i| supported[i])
        .is_some_and(|share| share >= MIN_SUPPORTED_BASE)
}

/// The share of a cluster's base points (within [`BASE_BAND_M`] of its lowest point `base`) for which
/// `test` holds; `None` without base points.
fn base_share(
    members: &[usize],
    points: &[Point3<f64>],
    plane: &Plane,
    base: f64,
    test: impl Fn(usize) -> bool,
) -> Option<f64> {
    let (hits, all) = members
        .iter()
        .filter(|&&i| plane.distance(&points[i]) <= base + BASE_BAND_M)
        .fold((0usize, 0usize), |(hits, all), &i| {
            (hits + usize::from(test(i)), all + 1)
        });
    (all > 0).then(|| hits as f64 / all as f64)
}

/// A base point with a point below the plane (deeper than the RANSAC distance) within this distance
/// continues below it, metres (more than the gap between the support band's top and bottom). Base points
/// are at least `min_height` up, so only points down to this depth can be that near.
const PASS_THROUGH_RADIUS_M: f64 = 0.04;
/// Largest fraction of a cluster's base points that may continue below the plane.
const MAX_PASS_THROUGH: f64 = 0.5;

/// Whether a cluster passes through the support plane instead of standing on it: most of its base points
/// have observed surface just below the plane next to them (`below`: the points under the plane). A chair's
/// back rising past the level of the desk behind it is cut by the plane there and continues below; an
/// object on the table ends at the table, which hides what is under it.
fn passes_through(
    members: &[usize],
    points: &[Point3<f64>],
    below: Option<&ImmutableKdTree<f64, 3>>,
    plane: &Plane,
    base: f64,
) -> bool {
    let Some(below) = below else {
        return false;
    };
    let r2 = PASS_THROUGH_RADIUS_M * PASS_THROUGH_RADIUS_M;
    base_share(members, points, plane, base, |i| {
        let p = &points[i];
        below
            .nearest_one::<SquaredEuclidean>(&[p.x, p.y, p.z])
            .distance
            <= r2
    })
    .is_some_and(|share| share > MAX_PASS_THROUGH)
}

/// Size of a point set, metres: its diameter (largest distance between two points), estimated from below
/// by two farthest-point sweeps (exact for boxes and segments, at least half the diameter always). Unlike
/// an axis-aligned box's diagonal it does not grow when the object is turned (by up to √3 for a laptop);
/// 0 for none.
fn extent_of<'a>(points: impl Iterator<Item = &'a Point3<f64>> + Clone) -> f64 {
    let Some(first) = points.clone().next() else {
        return 0.0;
    };
    let farthest = |from: &Point3<f64>| {
        points
            .clone()
            .max_by(|a, b| {
                (*a - from)
                    .norm_squared()
                    .total_cmp(&(*b - from).norm_squared())
            })
            .copied()
            .unwrap_or(*from)
    };
    let a = farthest(first);
    let b = farthest(&a);
    (b - a).norm()
}

/// Which of `points` lie on a wall: on one of the steep planes `walls`, in a connected planar piece larger
/// than any object (`max_extent`). A smaller steep piece is part of an object — a laptop's lid, the side of
/// a box — and RANSAC finds it as a plane all the same, so a plane alone does not make a wall. Pieces are
/// joined over [`WALL_PIECE_RADIUS_M`], wider than the clusters' radius, so that a far or oblique wall,
/// whose strided points lie farther apart, stays one piece.
fn wall_points(points: &[Point3<f64>], walls: &[Plane], settings: &DetectorSettings) -> Vec<bool> {
    let mut on_wall = vec![false; points.len()];
    for wall in walls {
        let members: Vec<usize> = (0..points.len())
            .filter(|&i| wall.distance(&points[i]).abs() < settings.ransac.inlier_distance)
            .collect();
        let planar: Vec<Point3<f64>> = members.iter().map(|&i| points[i]).collect();
        let radius = settings.cluster_radius.max(WALL_PIECE_RADIUS_M);
        for piece in cluster::euclidean_clusters(&planar, radius, 1) {
            if extent_of(piece.iter().map(|&k| &planar[k])) > settings.max_extent {
                for k in piece {
                    on_wall[members[k]] = true;
                }
            }
        }
    }
    on_wall
}

/// Neighbour distance that joins the points of a steep plane into pieces, metres: the strided points of a
/// wall lie this far apart only beyond 6 m at 320×240 (13 m at 640×480) straight on.
const WALL_PIECE_RADIUS_M: f64 = 0.05;

/// The embedded detector: support plane + Euclidean clusters of the points standing on it.
pub fn detect_on_support(
    frame: &Frame,
    settings: &DetectorSettings,
) -> Result<FrameDetections, SegmentError> {
    let stride = settings.stride.max(1);
    // Every stride-th pixel of the near field (the full image would only slow RANSAC down).
    let (points, pixels): (Vec<Point3<f64>>, Vec<(u32, u32)>) =
        crate::io::backproject_depth_pixels(&frame.camera, &frame.depth, |u, v, d| {
            u % stride == 0 && v % stride == 0 && f64::from(d) <= settings.far_field
        })
        .into_iter()
        .unzip();
    if points.len() < MIN_DETECTOR_POINTS {
        return Err(SegmentError::TooLittleDepth {
            frame: frame.index,
            valid: points.len(),
        });
    }
    let (planes, best_inliers) = dominant_planes(&points, settings);
    let Some((plane, clusters)) = choose_support(&planes, &points, settings) else {
        return Err(SegmentError::NoPlane {
            frame: frame.index,
            inliers: best_inliers,
            points: points.len(),
            min_fraction: 100.0 * settings.min_plane_fraction,
        });
    };
    let (labels, detections) = label_clusters(frame, &plane, &clusters, &pixels, settings);
    Ok(FrameDetections {
        frame: frame.index,
        labels,
        detections,
        support_plane: Some(plane),
    })
}

/// Fewest back-projected points the embedded detector works with (and that sequential RANSAC goes on
/// with after removing a plane).
const MIN_DETECTOR_POINTS: usize = 100;

/// Sequential RANSAC: the dominant planes of the view (table, floor, walls, panels), each with its normal
/// toward the camera, and the largest inlier count seen.
fn dominant_planes(points: &[Point3<f64>], settings: &DetectorSettings) -> (Vec<Plane>, usize) {
    let mut remaining: Vec<usize> = (0..points.len()).collect();
    let mut planes: Vec<Plane> = Vec::new();
    let mut best_inliers = 0;
    for attempt in 0..settings.max_planes.max(1) {
        let subset: Vec<Point3<f64>> = remaining.iter().map(|&i| points[i]).collect();
        let ransac = RansacSettings {
            seed: settings.ransac.seed + attempt as u64,
            ..settings.ransac
        };
        let Some((mut plane, flags)) = ransac_plane(&subset, &ransac, |_| true) else {
            break;
        };
        let inliers = flags.iter().filter(|f| **f).count();
        best_inliers = best_inliers.max(inliers);
        if (inliers as f64) < settings.min_plane_fraction * points.len() as f64 {
            break;
        }
        // Normal toward the camera (the camera centre is the origin).
        if plane.distance(&Point3::origin()) < 0.0 {
            plane = plane.flipped();
        }
        planes.push(plane);
        remaining = remaining
            .into_iter()
            .zip(flags)
            .filter(|(_, f)| !f)
            .map(|(i, _)| i)
            .collect();
        if remaining.len() < MIN_DETECTOR_POINTS {
            break;
        }
    }
    (planes, best_inliers)
}

/// The support: the acceptable plane (within the tilt limit of the up hint) with the most object points
/// standing on it, with those points' clusters; points on large pieces of the other, steep planes (walls,
/// panels behind the objects) are not objects.
fn choose_support(
    planes: &[Plane],
    points: &[Point3<f64>],
    settings: &DetectorSettings,
) -> Option<(Plane, Vec<Vec<usize>>)> {
    let cos_tilt = MAX_PLANE_TILT_DEG.to_radians().cos();
    let accept = |p: &Plane| {
        settings
            .up_hint
            .is_none_or(|up| p.normal.dot(&up).abs() >= cos_tilt)
    };
    let mut best: Option<(usize, Plane, Vec<Vec<usize>>)> = None;
    for (k, plane) in planes.iter().enumerate() {
        if !accept(plane) {
            continue;
        }
        let walls: Vec<Plane> = planes
            .iter()
            .enumerate()
            .filter(|(j, p)| *j != k && p.normal.dot(&plane.normal).abs() < WALL_COS)
            .map(|(_, p)| *p)
            .collect();
        let clusters = objects_on(plane, points, &walls, settings);
        let score: usize = clusters.iter().map(|c| c.len()).sum();
        if best.as_ref().is_none_or(|(s, _, _)| score > *s) {
            best = Some((score, *plane, clusters));
        }
    }
    best.map(|(_, plane, clusters)| (plane, clusters))
}

/// The label image of the clusters (one label each, from 1): valid full-resolution pixels above the plane
/// take the label of their strided cell.
fn label_clusters(
    frame: &Frame,
    plane: &Plane,
    clusters: &[Vec<usize>],
    pixels: &[(u32, u32)],
    settings: &DetectorSettings,
) -> (LabelImage, Vec<Detection>) {
    let cam = &frame.camera;
    let (w, h) = (frame.depth.width, frame.depth.height);
    let stride = settings.stride.max(1);
    let mut coarse =
        vec![0u16; (w as usize).div_ceil(stride as usize) * (h as usize).div_ceil(stride as usize)];
    let cw = (w as usize).div_ceil(stride as usize);
    let mut detections = Vec::new();
    for members in clusters {
        if detections.len() >= u16::MAX as usize - 1 {
            break;
        }
        let label = detections.len() as u16 + 1;
        for &i in members {
            let (u, v) = pixels[i];
            coarse[(v / stride) as usize * cw + (u / stride) as usize] = label;
        }
        detections.push(Detection {
            label,
            category: None,
            score: 1.0,
            pixels: 0,
            track_id: None,
        });
    }
    let mut labels = LabelImage {
        width: w,
        height: h,
        data: vec![0; (w * h) as usize],
    };
    for v in 0..h {
        for u in 0..w {
            let l = coarse[(v / stride) as usize * cw + (u / stride) as usize];
            let d = frame.depth.get(u, v) as f64;
            if l == 0 || d <= 0.0 || d > settings.far_field {
                continue;
            }
            let height = plane.distance(&cam.backproject(u as f64, v as f64, d));
            if height >= settings.min_height && height <= settings.max_height {
                labels.data[(v * w + u) as usize] = l;
                detections[l as usize - 1].pixels += 1;
            }
        }
    }
    (labels, detections)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Grid spacing of the synthetic point sets, metres (about the detector's strided spacing at 1 m).
    const STEP: f64 = 0.008;

    /// Points of the rectangle `origin + i·STEP·a + j·STEP·b` (unit `a`, `b`), `na × nb` of them.
    fn patch(
        origin: Point3<f64>,
        a: Vector3<f64>,
        b: Vector3<f64>,
        na: usize,
        nb: usize,
    ) -> Vec<Point3<f64>> {
        (0..na)
            .flat_map(|i| {
                (0..nb).map(move |j| origin + a * (i as f64 * STEP) + b * (j as f64 * STEP))
            })
            .collect()
    }

    /// A 1.2 × 1.0 m table at y = 0 (normal +y), its points on the plane.
    fn table() -> Vec<Point3<f64>> {
        patch(
            Point3::new(-0.6, 0.0, -0.5),
            Vector3::x(),
            Vector3::z(),
            150,
            125,
        )
    }

    fn support() -> Plane {
        Plane {
            normal: Vector3::y(),
            offset: 0.0,
        }
    }

    /// A plane through `point` with unit normal `normal`.
    fn plane_at(point: Point3<f64>, normal: Vector3<f64>) -> Plane {
        let normal = normal.normalize();
        Plane {
            normal,
            offset: normal.dot(&point.coords),
        }
    }

    #[test]
    fn a_laptop_lid_found_as_a_plane_stays_with_its_laptop() {
        let mut points = table();
        // Base: a 0.32 × 0.22 m keyboard 1.5 cm above the table.
        let base = patch(
            Point3::new(0.0, 0.015, 0.0),
            Vector3::x(),
            Vector3::z(),
            40,
            28,
        );
        // Lid: from the hinge at the base's back edge, 0.22 m long, leaning back 15°.
        let up = Vector3::new(0.0, 15f64.to_radians().cos(), -15f64.to_radians().sin());
        let lid = patch(Point3::new(0.0, 0.02, 0.0), Vector3::x(), up, 40, 28);
        let lid_plane = plane_at(Point3::new(0.0, 0.02, 0.0), Vector3::x().cross(&up));
        let n_object = base.len() + lid.len();
        points.extend(base);
        points.extend(lid);
        let clusters = objects_on(
            &support(),
            &points,
            &[lid_plane],
            &DetectorSettings::default(),
        );
        assert_eq!(clusters.len(), 1, "one laptop");
        assert!(
            clusters[0].len() as f64 > 0.95 * n_object as f64,
            "lid and base in one cluster: {} of {n_object} points",
            clusters[0].len()
        );
    }

    #[test]
    fn a_wall_larger_than_any_object_is_not_one() {
        let mut points = table();
        // A 1.2 m wide wall at the table's back edge, 0.4 m high, and a box standing in front of it.
        points.extend(patch(
            Point3::new(-0.6, 0.0, -0.5),
            Vector3::x(),
            Vector3::y(),
            150,
            50,
        ));
        let box_side = patch(
            Point3::new(0.0, 0.0, 0.0),
            Vector3::x(),
            Vector3::y(),
            12,
            12,
        );
        points.extend(box_side.iter().copied());
        let wall = plane_at(Point3::new(0.0, 0.0, -0.5), Vector3::z());
        let clusters = objects_on(&support(), &points, &[wall], &DetectorSettings::default());
        assert_eq!(clusters.len(), 1, "only the box");
        let box_points = clusters[0]
            .iter()
            .filter(|&&i| points[i].z.abs() < 1e-9)
            .count();
        assert_eq!(box_points, clusters[0].len());
    }

    #[test]
    fn a_board_passing_through_the_plane_is_not_on_it() {
        let mut points = table();
        // A board in front of the table's edge, from 0.3 m below the table's level to 0.2 m above it (a
        // chair's back seen past the desk), with its foot next to the table's edge.
        points.extend(patch(
            Point3::new(0.0, -0.3, 0.53),
            Vector3::x(),
            Vector3::y(),
            30,
            62,
        ));
        // A can-sized box on the table.
        points.extend(patch(
            Point3::new(-0.3, 0.0, 0.0),
            Vector3::x(),
            Vector3::y(),
            10,
            15,
        ));
        let clusters = objects_on(&support(), &points, &[], &DetectorSettings::default());
        assert_eq!(clusters.len(), 1, "only the box on the table");
        assert!(clusters[0].iter().all(|&i| points[i].x < -0.2));
    }

    #[test]
    fn the_size_of_a_turned_cluster_is_its_diameter() {
        // A 0.4 m segment turned 45° about two axes: its bounding box's diagonal is larger.
        let d = Vector3::new(1.0, 1.0, 1.0).normalize();
        let points: Vec<Point3<f64>> = (0..=40)
            .map(|i| Point3::from(d * (i as f64 * 0.01)))
            .collect();
        assert!((extent_of(points.iter()) - 0.4).abs() < 1e-9);
        assert_eq!(extent_of([].iter()), 0.0);
    }
}
