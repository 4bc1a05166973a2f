//! Association of per-frame detections into object tracks across the whole sequence, using the camera
//! poses: every detection is lifted to world points; candidate tracks are gated by category and 3D
//! distance and scored by 3D point overlap and by the 2D IoU of the track's projection into the frame; each
//! frame is assigned with the Hungarian algorithm including a "new track" option. A view from another side
//! shares no surface points with the track: there the track's points projected into the frame must fall
//! inside the detection's mask (the silhouette of an object contains the projection of all its surface).
//! Detections that carry the recording's own track id skip all that and join the track of that id. At
//! the end, tracks that overlap in 3D are merged and tracks seen in too few frames dropped.

pub mod hungarian;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Point3};

use crate::io::{DepthImage, Frame, LabelImage};
use crate::segment::FrameDetections;

/// Settings of the association (metres unless noted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerSettings {
    /// Depth beyond this is ignored (method §5.2 far field).
    pub far_field: f64,
    /// Points whose depth differs from the detection's median depth by more than this are boundary
    /// outliers (background seen through mask edges).
    pub depth_outlier: f64,
    /// Points kept per detection (uniform subsample).
    pub max_points_per_view: usize,
    /// Points kept per track (uniform subsample of the union).
    pub max_points_per_track: usize,
    /// A detection and a track are candidates if their centroids are closer than this plus the track's
    /// radius.
    pub gate_distance: f64,
    /// Point-to-point distance that counts as overlap.
    pub overlap_radius: f64,
    /// Smallest association score (0..1) to join an existing track instead of starting a new one.
    pub min_score: f64,
    /// Weight of the 3D overlap in the score (the 2D IoU gets the rest).
    pub overlap_weight: f64,
    /// Tracks are merged when more than this fraction of one track's points lie on the other (the part of
    /// an object on its whole).
    pub merge_overlap: f64,
    /// Point distance that counts as overlap when merging tracks (looser than for association: the two
    /// tracks may have seen different sides of the object).
    pub merge_radius: f64,
    /// Tracks seen in fewer frames are dropped.
    pub min_views: usize,
    /// Detections with fewer valid points are ignored.
    pub min_points: usize,
    /// The recording's mask labels are instance ids, the same object keeping its label in every frame:
    /// each label is used as the track id (for recordings that carry no `track_id`).
    pub labels_are_track_ids: bool,
}

/// Below this 3D point overlap a detection sees the track from another side, and the projection test of
/// [`WIDE_BASELINE_MIN_CONTAINMENT`] decides (fraction).
pub const WIDE_BASELINE_MAX_OVERLAP: f64 = 0.05;
/// Smallest fraction of the track's points (among those projecting into the image) that must fall inside
/// the detection's mask for a view from another side to join the track.
pub const WIDE_BASELINE_MIN_CONTAINMENT: f64 = 0.6;
/// Score of a wide-baseline match per unit of containment (0.5 × at least 0.6 clears the default
/// `min_score` of 0.25, while a match with surface overlap still scores higher).
pub const WIDE_BASELINE_WEIGHT: f64 = 0.5;

impl Default for TrackerSettings {
    fn default() -> Self {
        Self {
            far_field: 2.0,
            depth_outlier: 0.15,
            max_points_per_view: 600,
            max_points_per_track: 4000,
            gate_distance: 0.1,
            overlap_radius: 0.012,
            min_score: 0.25,
            overlap_weight: 0.5,
            merge_overlap: 0.5,
            merge_radius: 0.03,
            min_views: 2,
            min_points: 30,
            labels_are_track_ids: false,
        }
    }
}

/// One view of a track: which detection of which frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackView {
    /// Frame index.
    pub frame: usize,
    /// Label of the detection in that frame's label image.
    pub label: u16,
    /// Valid depth pixels of the detection.
    pub pixels: usize,
}

/// One physical object: its views and its accumulated world points.
#[derive(Debug, Clone)]
pub struct Track {
    /// Track id (0-based, in order of creation after merging and dropping).
    pub id: usize,
    /// Category, if any detection had one (the most frequent).
    pub category: Option<String>,
    /// Views, in frame order.
    pub views: Vec<TrackView>,
    /// World points (subsampled), metres.
    pub points: Vec<Point3<f64>>,
    /// The recording's id of this object, when its detections carried one.
    pub recorded_id: Option<u64>,
    categories: Vec<String>,
}

impl Track {
    /// Centroid of the points, world frame.
    pub fn centroid(&self) -> Point3<f64> {
        centroid(&self.points)
    }
}

/// A detection lifted to the world.
struct Lifted {
    label: u16,
    track_id: Option<u64>,
    category: Option<String>,
    pixels: usize,
    points: Vec<Point3<f64>>,
    /// Row-major pixel indices, ascending (as `lift` collects them).
    mask: Vec<u32>,
}

fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    if points.is_empty() {
        return Point3::origin();
    }
    Point3::from(
        points
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / points.len() as f64,
    )
}

fn radius(points: &[Point3<f64>], c: &Point3<f64>) -> f64 {
    points.iter().map(|p| (p - c).norm()).fold(0.0, f64::max)
}

fn subsample(points: Vec<Point3<f64>>, max: usize) -> Vec<Point3<f64>> {
    if points.len() <= max {
        return points;
    }
    let step = points.len() as f64 / max as f64;
    (0..max)
        .map(|i| points[(i as f64 * step) as usize])
        .collect()
}

/// Pixels (row-major index, depth in metres) of the detections `labels` in `label_image` that an object's
/// view keeps: valid depth within the far field, and within `depth_outlier` of the view's median depth
/// (background seen through the mask edges is dropped). The same cleaning serves association and fitting.
pub fn clean_view_pixels(
    depth: &DepthImage,
    label_image: &LabelImage,
    labels: &[u16],
    s: &TrackerSettings,
) -> Vec<(u32, f64)> {
    let pixels: Vec<(u32, f64)> = label_image
        .data
        .iter()
        .zip(&depth.data)
        .enumerate()
        .filter(|(_, (l, d))| labels.contains(l) && **d > 0.0 && (**d as f64) <= s.far_field)
        .map(|(i, (_, d))| (i as u32, *d as f64))
        .collect();
    without_depth_outliers(pixels, s)
}

/// [`clean_view_pixels`] of each label of `labels` alone, in one pass over the image.
fn clean_pixels_per_label(
    depth: &DepthImage,
    label_image: &LabelImage,
    labels: &[u16],
    s: &TrackerSettings,
) -> Vec<Vec<(u32, f64)>> {
    let mut per_label: Vec<Vec<(u32, f64)>> = vec![Vec::new(); labels.len()];
    for (i, (l, d)) in label_image.data.iter().zip(&depth.data).enumerate() {
        if !(*d > 0.0 && (*d as f64) <= s.far_field) {
            continue;
        }
        for (k, _) in labels.iter().enumerate().filter(|(_, m)| *m == l) {
            per_label[k].push((i as u32, *d as f64));
        }
    }
    per_label
        .into_iter()
        .map(|p| without_depth_outliers(p, s))
        .collect()
}

/// `pixels` without those farther than `depth_outlier` from their median depth.
fn without_depth_outliers(mut pixels: Vec<(u32, f64)>, s: &TrackerSettings) -> Vec<(u32, f64)> {
    if pixels.is_empty() {
        return pixels;
    }
    let mut depths: Vec<f64> = pixels.iter().map(|p| p.1).collect();
    let mid = depths.len() / 2;
    let median = *depths.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
    pixels.retain(|p| (p.1 - median).abs() <= s.depth_outlier);
    pixels
}

/// Lifts each detection of a frame to world points (far field, median-depth outlier rejection).
fn lift(
    frame: &Frame,
    detections: &FrameDetections,
    world_from_camera: &Isometry3<f64>,
    s: &TrackerSettings,
) -> Vec<Lifted> {
    let w = frame.depth.width;
    let labels: Vec<u16> = detections.detections.iter().map(|d| d.label).collect();
    let per_label = clean_pixels_per_label(&frame.depth, &detections.labels, &labels, s);
    detections
        .detections
        .iter()
        .zip(per_label)
        .filter_map(|(d, pixels)| {
            if pixels.len() < s.min_points {
                return None;
            }
            let mask: Vec<u32> = pixels.iter().map(|p| p.0).collect();
            let points: Vec<Point3<f64>> = pixels
                .iter()
                .map(|&(i, z)| {
                    world_from_camera * frame.camera.backproject((i % w) as f64, (i / w) as f64, z)
                })
                .collect();
            Some(Lifted {
                label: d.label,
                track_id: d
                    .track_id
                    .or(s.labels_are_track_ids.then_some(u64::from(d.label))),
                category: d.category.clone(),
                pixels: mask.len(),
                points: subsample(points, s.max_points_per_view),
                mask,
            })
        })
        .collect()
}

/// Fraction of `points` within `radius` of some point of `tree`.
fn overlap(tree: &ImmutableKdTree<f64, 3>, points: &[Point3<f64>], radius: f64) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let r2 = radius * radius;
    let near = points
        .iter()
        .filter(|p| {
            tree.nearest_one::<SquaredEuclidean>(&[p.x, p.y, p.z])
                .distance
                <= r2
        })
        .count();
    near as f64 / points.len() as f64
}

fn tree_of(points: &[Point3<f64>]) -> ImmutableKdTree<f64, 3> {
    let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    ImmutableKdTree::new_from_slice(&coords)
}

/// The pixels (u, v, rounded; possibly outside the image) that the track's points in front of the camera
/// project to.
fn projected_pixels<'a>(
    track: &'a Track,
    frame: &'a Frame,
    camera_from_world: &'a Isometry3<f64>,
) -> impl Iterator<Item = (i64, i64)> + 'a {
    track.points.iter().filter_map(move |p| {
        frame
            .camera
            .project(&(camera_from_world * p))
            .map(|uv| (uv.x.round() as i64, uv.y.round() as i64))
    })
}

/// 2D IoU of a track's projection (points splatted 3×3) and a detection mask (ascending pixel indices).
fn projected_iou(
    track: &Track,
    frame: &Frame,
    camera_from_world: &Isometry3<f64>,
    mask: &[u32],
) -> f64 {
    let (w, h) = (frame.camera.width as i64, frame.camera.height as i64);
    // Sorted pixel lists intersected by a merge: cheaper than hashing every splatted pixel.
    let mut hit: Vec<u32> = Vec::new();
    for (u, v) in projected_pixels(track, frame, camera_from_world) {
        for dv in -1..=1 {
            for du in -1..=1 {
                let (uu, vv) = (u + du, v + dv);
                if uu >= 0 && vv >= 0 && uu < w && vv < h {
                    hit.push((vv * w + uu) as u32);
                }
            }
        }
    }
    if hit.is_empty() {
        return 0.0;
    }
    hit.sort_unstable();
    hit.dedup();
    debug_assert!(mask.windows(2).all(|p| p[0] < p[1]), "masks are ascending");
    let (mut i, mut j, mut inter) = (0, 0, 0usize);
    while let (Some(a), Some(b)) = (hit.get(i), mask.get(j)) {
        match a.cmp(b) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                inter += 1;
                i += 1;
                j += 1;
            }
        }
    }
    let union = hit.len() + mask.len() - inter;
    inter as f64 / union.max(1) as f64
}

/// Fraction of a track's points that project inside `mask` (row-major pixel indices), among those that
/// project into the image in front of the camera; 0 when none does.
fn containment(
    track: &Track,
    frame: &Frame,
    camera_from_world: &Isometry3<f64>,
    mask: &[u32],
) -> f64 {
    let (w, h) = (frame.camera.width as i64, frame.camera.height as i64);
    let mut inside_mask = vec![false; (w * h) as usize];
    for &i in mask {
        if let Some(m) = inside_mask.get_mut(i as usize) {
            *m = true;
        }
    }
    let (mut in_image, mut in_mask) = (0usize, 0usize);
    for (u, v) in projected_pixels(track, frame, camera_from_world) {
        if u >= 0 && v >= 0 && u < w && v < h {
            in_image += 1;
            if inside_mask[(v * w + u) as usize] {
                in_mask += 1;
            }
        }
    }
    if in_image == 0 {
        return 0.0;
    }
    in_mask as f64 / in_image as f64
}

fn compatible(a: &Option<String>, b: &Option<String>) -> bool {
    match (a, b) {
        (Some(x), Some(y)) => x == y,
        _ => true,
    }
}

/// Associates the detections of all frames into tracks. `frames` and `detections` are in the same order;
/// frames without a pose are skipped.
pub fn associate(frames: &[(Frame, FrameDetections)], settings: &TrackerSettings) -> Vec<Track> {
    let mut tracker = Tracker::new(*settings);
    for (frame, dets) in frames {
        tracker.push(frame, dets);
    }
    tracker.finish()
}

/// Incremental association: frames are pushed one at a time (in sequence order), so a long recording never
/// has to be held in memory; [`Tracker::finish`] merges and filters the tracks.
#[derive(Debug, Clone)]
pub struct Tracker {
    settings: TrackerSettings,
    tracks: Vec<Track>,
}

impl Tracker {
    /// An empty tracker.
    pub fn new(settings: TrackerSettings) -> Self {
        Self {
            settings,
            tracks: Vec::new(),
        }
    }

    /// Tracks so far (before merging).
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether no track was started yet.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Assigns the detections of one frame; a frame without a pose is ignored.
    pub fn push(&mut self, frame: &Frame, dets: &FrameDetections) {
        let settings = &self.settings;
        let tracks = &mut self.tracks;
        let Some(world_from_camera) = frame.world_from_camera else {
            return;
        };
        let camera_from_world = world_from_camera.inverse();
        let (with_id, lifted): (Vec<Lifted>, Vec<Lifted>) =
            lift(frame, dets, &world_from_camera, settings)
                .into_iter()
                .partition(|d| d.track_id.is_some());
        // The recording knows which object each of these is.
        for d in with_id {
            let view = TrackView {
                frame: frame.index,
                label: d.label,
                pixels: d.pixels,
            };
            match tracks.iter_mut().find(|t| t.recorded_id == d.track_id) {
                Some(t) => join(t, view, d, settings),
                None => tracks.push(new_track(view, d)),
            }
        }
        for t in tracks.iter_mut() {
            t.category = majority(&t.categories);
        }
        if lifted.is_empty() {
            return;
        }
        // Tracks of the recording's ids take no detection without one.
        let open: Vec<usize> = (0..tracks.len())
            .filter(|&j| tracks[j].recorded_id.is_none())
            .collect();
        let trees: Vec<ImmutableKdTree<f64, 3>> =
            open.iter().map(|&j| tree_of(&tracks[j].points)).collect();
        let (n, m) = (lifted.len(), open.len());
        // Columns: the m tracks, then one "new track" column per detection.
        let cols = m + n;
        let mut costs = vec![1.0; n * cols];
        for (i, d) in lifted.iter().enumerate() {
            let c = centroid(&d.points);
            for (j, t) in open.iter().map(|&j| &tracks[j]).enumerate() {
                let tc = t.centroid();
                let gated = compatible(&d.category, &t.category)
                    && (c - tc).norm() <= settings.gate_distance + radius(&t.points, &tc);
                if gated {
                    let o = overlap(&trees[j], &d.points, settings.overlap_radius);
                    let iou = projected_iou(t, frame, &camera_from_world, &d.mask);
                    let mut score =
                        settings.overlap_weight * o + (1.0 - settings.overlap_weight) * iou;
                    if o < WIDE_BASELINE_MAX_OVERLAP {
                        let inside = containment(t, frame, &camera_from_world, &d.mask);
                        if inside >= WIDE_BASELINE_MIN_CONTAINMENT {
                            score = score.max(WIDE_BASELINE_WEIGHT * inside);
                        }
                    }
                    costs[i * cols + j] = 1.0 - score;
                } else {
                    // Impossible pairs cost more than any new track.
                    costs[i * cols + j] = 2.0;
                }
            }
            for k in 0..n {
                costs[i * cols + m + k] = if k == i {
                    1.0 - settings.min_score
                } else {
                    3.0
                };
            }
        }
        let assignment = hungarian::assign(&costs, n, cols);
        for (i, d) in lifted.into_iter().enumerate() {
            let j = assignment[i];
            let view = TrackView {
                frame: frame.index,
                label: d.label,
                pixels: d.pixels,
            };
            if j < m && costs[i * cols + j] < 1.0 - settings.min_score {
                join(&mut tracks[open[j]], view, d, settings);
            } else {
                tracks.push(new_track(view, d));
            }
        }
        for t in tracks.iter_mut() {
            t.category = majority(&t.categories);
        }
    }

    /// Merges tracks that overlap in 3D, drops those seen in too few frames and numbers the rest.
    pub fn finish(self) -> Vec<Track> {
        let settings = &self.settings;
        let mut tracks = merge_overlapping(self.tracks, settings);
        tracks.retain(|t| t.views.len() >= settings.min_views);
        for (id, t) in tracks.iter_mut().enumerate() {
            t.id = id;
            t.views.sort_by_key(|v| v.frame);
        }
        tracks
    }
}

/// Adds a detection to a track (points subsampled to the track's budget).
fn join(t: &mut Track, view: TrackView, d: Lifted, settings: &TrackerSettings) {
    t.views.push(view);
    t.categories.extend(d.category);
    let mut pts = std::mem::take(&mut t.points);
    pts.extend(d.points);
    t.points = subsample(pts, settings.max_points_per_track);
}

/// A track started by one detection.
fn new_track(view: TrackView, d: Lifted) -> Track {
    Track {
        id: 0,
        category: d.category.clone(),
        views: vec![view],
        points: d.points,
        recorded_id: d.track_id,
        categories: d.category.into_iter().collect(),
    }
}

fn majority(categories: &[String]) -> Option<String> {
    let mut counts: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for c in categories {
        *counts.entry(c).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by_key(|(_, n)| *n)
        .map(|(c, _)| c.to_string())
}

fn merge_overlapping(mut tracks: Vec<Track>, s: &TrackerSettings) -> Vec<Track> {
    loop {
        let mut merged = false;
        'outer: for a in 0..tracks.len() {
            for b in a + 1..tracks.len() {
                if !compatible(&tracks[a].category, &tracks[b].category)
                    || tracks[a].recorded_id.is_some()
                    || tracks[b].recorded_id.is_some()
                {
                    // The recording's ids already say which detections are one object.
                    continue;
                }
                // Tracks may share frames: an object split into two detections in some frames (a bowl's rim
                // seen as two arcs) still overlaps the track of the whole object in 3D. The part's points lie
                // on the whole; the part is taken to be the track with fewer points. (Measuring both
                // directions, for tracks that are both at the point budget, cost a camera on the
                // development clutter scenes: its track's fit became implausible.)
                let (part, whole) = if tracks[a].points.len() <= tracks[b].points.len() {
                    (a, b)
                } else {
                    (b, a)
                };
                let o = overlap(
                    &tree_of(&tracks[whole].points),
                    &tracks[part].points,
                    s.merge_radius,
                );
                if o > s.merge_overlap {
                    let t = tracks.remove(b);
                    let keep = &mut tracks[a];
                    keep.views.extend(t.views);
                    keep.categories.extend(t.categories);
                    let mut pts = std::mem::take(&mut keep.points);
                    pts.extend(t.points);
                    keep.points = subsample(pts, s.max_points_per_track);
                    keep.category = majority(&keep.categories);
                    merged = true;
                    break 'outer;
                }
            }
        }
        if !merged {
            return tracks;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(points: Vec<Point3<f64>>, frame: usize) -> Track {
        Track {
            id: 0,
            category: None,
            views: vec![TrackView {
                frame,
                label: 1,
                pixels: points.len(),
            }],
            points,
            recorded_id: None,
            categories: Vec::new(),
        }
    }

    fn grid(x0: f64, nx: usize, nz: usize) -> Vec<Point3<f64>> {
        (0..nx)
            .flat_map(|i| {
                (0..nz).map(move |j| Point3::new(x0 + i as f64 * 0.01, 0.0, j as f64 * 0.01))
            })
            .collect()
    }

    #[test]
    fn a_part_seen_alone_merges_into_the_track_of_the_whole() {
        // The whole object (0.4 × 0.2 m) and, from other frames, only its left quarter: every point of the
        // part lies on the whole, a quarter of the whole lies on the part.
        let whole = track(grid(0.0, 40, 20), 0);
        let part = track(grid(0.0, 10, 20), 1);
        let merged = merge_overlapping(vec![part, whole], &TrackerSettings::default());
        assert_eq!(merged.len(), 1);
        assert_eq!(merged[0].views.len(), 2);
        // Two objects side by side, 10 cm apart, stay two.
        let left = track(grid(0.0, 10, 20), 0);
        let right = track(grid(0.2, 10, 20), 1);
        assert_eq!(
            merge_overlapping(vec![left, right], &TrackerSettings::default()).len(),
            2
        );
    }
}
