//! External detections in the COCO instance-segmentation format, as Detectron2, MMDetection and Ultralytics
//! write them: a dataset (`images`, `categories`, `annotations`) or a bare results list (`image_id`,
//! `category_id`, `score`, `segmentation`). Masks are run-length encoded (compressed string counts or
//! integer counts, column-major as COCO defines them) or polygons, rasterized as pycocotools rasterizes them.
//!
//! [`CocoDetections::attach`] wraps any [`FrameSource`] so that its frames carry the file's masks instead of
//! their own: the images are matched to the frames by file name (docs/coco.md).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{Frame, FrameMeta, FrameSource, Instance, InstanceMasks, LabelImage, SequenceError};
use super::{SequenceFormat, first_frames};

/// Detections scoring below this are ignored by default (Detectron2's and MMDetection's results lists keep
/// everything above 0.05; most of that is noise for mapping).
pub const DEFAULT_MIN_SCORE: f32 = 0.5;

/// How far a polygon vertex may lie outside the image, pixels, before the polygon is an error: detectors
/// that trace masks into polygons round onto the border.
pub const POLYGON_BOUNDS_TOLERANCE_PX: f64 = 0.5;

/// pycocotools rasterizes a polygon on a grid this many times finer than the pixels.
const POLYGON_UPSAMPLING: f64 = 5.0;

/// The 80 categories of COCO 2017 by their dataset ids (1–90 with gaps), used for a bare results list, which
/// names no categories (Ultralytics and Detectron2 write these ids for COCO-trained models).
pub const COCO_CATEGORIES: [(u64, &str); 80] = [
    (1, "person"),
    (2, "bicycle"),
    (3, "car"),
    (4, "motorcycle"),
    (5, "airplane"),
    (6, "bus"),
    (7, "train"),
    (8, "truck"),
    (9, "boat"),
    (10, "traffic light"),
    (11, "fire hydrant"),
    (13, "stop sign"),
    (14, "parking meter"),
    (15, "bench"),
    (16, "bird"),
    (17, "cat"),
    (18, "dog"),
    (19, "horse"),
    (20, "sheep"),
    (21, "cow"),
    (22, "elephant"),
    (23, "bear"),
    (24, "zebra"),
    (25, "giraffe"),
    (27, "backpack"),
    (28, "umbrella"),
    (31, "handbag"),
    (32, "tie"),
    (33, "suitcase"),
    (34, "frisbee"),
    (35, "skis"),
    (36, "snowboard"),
    (37, "sports ball"),
    (38, "kite"),
    (39, "baseball bat"),
    (40, "baseball glove"),
    (41, "skateboard"),
    (42, "surfboard"),
    (43, "tennis racket"),
    (44, "bottle"),
    (46, "wine glass"),
    (47, "cup"),
    (48, "fork"),
    (49, "knife"),
    (50, "spoon"),
    (51, "bowl"),
    (52, "banana"),
    (53, "apple"),
    (54, "sandwich"),
    (55, "orange"),
    (56, "broccoli"),
    (57, "carrot"),
    (58, "hot dog"),
    (59, "pizza"),
    (60, "donut"),
    (61, "cake"),
    (62, "chair"),
    (63, "couch"),
    (64, "potted plant"),
    (65, "bed"),
    (67, "dining table"),
    (70, "toilet"),
    (72, "tv"),
    (73, "laptop"),
    (74, "mouse"),
    (75, "remote"),
    (76, "keyboard"),
    (77, "cell phone"),
    (78, "microwave"),
    (79, "oven"),
    (80, "toaster"),
    (81, "sink"),
    (82, "refrigerator"),
    (84, "book"),
    (85, "clock"),
    (86, "vase"),
    (87, "scissors"),
    (88, "teddy bear"),
    (89, "hair drier"),
    (90, "toothbrush"),
];

/// Which detector categories become which sdfest categories; the rest are ignored (and counted).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CategoryMap {
    /// Detector category name (lower case) → sdfest category.
    map: BTreeMap<String, String>,
}

impl Default for CategoryMap {
    /// COCO's `cup` → mug, `bowl`, `bottle` and `laptop` as themselves, and sdfest's own category names as
    /// themselves (for files written with them, such as `tests/fixtures/coco/tabletop_coco.json`).
    fn default() -> Self {
        let pairs = [
            ("cup", "mug"),
            ("mug", "mug"),
            ("bowl", "bowl"),
            ("bottle", "bottle"),
            ("laptop", "laptop"),
            ("can", "can"),
            ("camera", "camera"),
        ];
        Self {
            map: pairs
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        }
    }
}

impl CategoryMap {
    /// A map from `(detector name, sdfest category)` pairs; names are compared case-insensitively.
    pub fn from_pairs<'a>(pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Self {
        Self {
            map: pairs
                .into_iter()
                .map(|(k, v)| (k.trim().to_lowercase(), v.to_string()))
                .collect(),
        }
    }

    /// Reads a TOML file of `"detector name" = "sdfest category"` lines (it replaces the default map).
    pub fn read(path: &Path) -> Result<Self, SequenceError> {
        let text = std::fs::read_to_string(path).map_err(|e| SequenceError::io("read", path, e))?;
        let table: toml::Table = toml::from_str(&text)
            .map_err(|e| SequenceError::bad_file(path, format!("not a TOML table: {e}")))?;
        let mut map = BTreeMap::new();
        for (key, value) in table {
            let Some(category) = value.as_str().filter(|v| !v.trim().is_empty()) else {
                return Err(SequenceError::bad_file(
                    path,
                    format!(
                        "'{key}' must map to an sdfest category name (a non-empty string), got {value}"
                    ),
                ));
            };
            map.insert(key.trim().to_lowercase(), category.trim().to_string());
        }
        if map.is_empty() {
            return Err(SequenceError::bad_file(
                path,
                "maps no category: every detection would be ignored",
            ));
        }
        Ok(Self { map })
    }

    /// The sdfest category of a detector category, if mapped.
    pub fn get(&self, name: &str) -> Option<&str> {
        self.map
            .get(&name.trim().to_lowercase())
            .map(String::as_str)
    }

    /// The `(detector name, sdfest category)` pairs.
    pub fn pairs(&self) -> impl Iterator<Item = (&str, &str)> {
        self.map.iter().map(|(k, v)| (k.as_str(), v.as_str()))
    }
}

/// A mask as the file gives it, validated but not yet decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Segmentation {
    /// Run lengths, column-major, starting with background; they sum to `height × width`.
    Rle {
        /// Rows.
        height: u32,
        /// Columns.
        width: u32,
        /// Alternating background / foreground run lengths.
        counts: Vec<u32>,
    },
    /// Polygons in pixel coordinates (`x0, y0, x1, y1, …`; the image spans `[0, width] × [0, height]`),
    /// united.
    Polygons(Vec<Vec<f64>>),
}

impl Segmentation {
    /// Parses a COCO `segmentation` value (an RLE object with `size` and `counts`, or a list of polygons);
    /// `what` names it in errors.
    pub fn parse(value: &Value, what: &str) -> Result<Self, String> {
        parse_segmentation(value, what)
    }

    /// The binary mask, row-major, `height × width`. Errors when an RLE's size is not the image's or a
    /// polygon leaves the image (by more than [`POLYGON_BOUNDS_TOLERANCE_PX`]).
    pub fn decode(&self, width: u32, height: u32) -> Result<Vec<bool>, String> {
        match self {
            Segmentation::Rle {
                height: h,
                width: w,
                counts,
            } => {
                if (*w, *h) != (width, height) {
                    return Err(format!(
                        "RLE size is {w}x{h} (segmentation.size [{h}, {w}]) but the frame is {width}x{height}"
                    ));
                }
                Ok(rle_to_mask(counts, width, height))
            }
            Segmentation::Polygons(parts) => {
                let mut mask = vec![false; width as usize * height as usize];
                for (k, part) in parts.iter().enumerate() {
                    check_polygon_bounds(part, width, height)
                        .map_err(|e| format!("polygon {k}: {e}"))?;
                    let counts = polygon_rle(part, width, height);
                    for (m, v) in mask.iter_mut().zip(rle_to_mask(&counts, width, height)) {
                        *m |= v;
                    }
                }
                Ok(mask)
            }
        }
    }
}

/// Decodes the compressed RLE string of pycocotools: each count is a little-endian sequence of 5-bit
/// groups, one printable character (`'0' + group`) each, bit 5 set on all but the last group and bit 4 of
/// the last group its sign; from the third count on, the value is a difference to the count two back.
pub fn decode_compressed_counts(text: &str) -> Result<Vec<u32>, String> {
    const CONTINUE: u32 = 0x20;
    const SIGN: u32 = 0x10;
    const GROUP_BITS: u32 = 5;
    let mut counts: Vec<i64> = Vec::new();
    let mut chars = text.bytes().enumerate().peekable();
    while chars.peek().is_some() {
        let mut value: i64 = 0;
        let mut shift = 0u32;
        loop {
            let Some((pos, byte)) = chars.next() else {
                return Err("compressed RLE ends inside a count".into());
            };
            let group = u32::from(byte).wrapping_sub(u32::from(b'0'));
            if group >= 0x40 {
                return Err(format!(
                    "compressed RLE has character {:?} at position {pos}, outside '0'..'o'",
                    byte as char
                ));
            }
            if shift >= 60 {
                return Err(format!(
                    "compressed RLE count at position {pos} is too long"
                ));
            }
            value |= i64::from(group & 0x1f) << shift;
            shift += GROUP_BITS;
            if group & CONTINUE == 0 {
                if group & SIGN != 0 {
                    value |= -1i64 << shift;
                }
                break;
            }
        }
        if counts.len() > 2 {
            value += counts[counts.len() - 2];
        }
        counts.push(value);
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(k, c)| {
            u32::try_from(c)
                .map_err(|_| format!("compressed RLE count {k} is {c}, not a pixel count"))
        })
        .collect()
}

/// The row-major mask of column-major run lengths (which must sum to `width × height`).
fn rle_to_mask(counts: &[u32], width: u32, height: u32) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let mut mask = vec![false; w * h];
    let mut at = 0usize;
    for (k, &run) in counts.iter().enumerate() {
        let run = run as usize;
        if k % 2 == 1 {
            for i in at..(at + run).min(w * h) {
                // Column-major index i: column i / h, row i % h.
                mask[(i % h) * w + i / h] = true;
            }
        }
        at += run;
    }
    mask
}

fn check_polygon_bounds(xy: &[f64], width: u32, height: u32) -> Result<(), String> {
    if xy.len() < 6 || !xy.len().is_multiple_of(2) {
        return Err(format!(
            "{} coordinates: a polygon needs at least 3 (x, y) vertices",
            xy.len()
        ));
    }
    let t = POLYGON_BOUNDS_TOLERANCE_PX;
    for (k, v) in xy.chunks_exact(2).enumerate() {
        let (x, y) = (v[0], v[1]);
        let inside = x.is_finite()
            && y.is_finite()
            && x >= -t
            && y >= -t
            && x <= f64::from(width) + t
            && y <= f64::from(height) + t;
        if !inside {
            return Err(format!(
                "vertex {k} ({x}, {y}) lies outside the {width}x{height} image"
            ));
        }
    }
    Ok(())
}

/// The column-major run lengths of one polygon, computed as pycocotools computes them (so that a polygon
/// gives the same pixels as in the tools that wrote it): the vertices are rounded onto a grid
/// [`POLYGON_UPSAMPLING`] times finer than the pixels, the outline is traced densely on that grid, and
/// where it crosses a pixel column's centre line the pixel rows below the crossing toggle in or out.
fn polygon_rle(xy: &[f64], width: u32, height: u32) -> Vec<u32> {
    let s = POLYGON_UPSAMPLING;
    // C's (int) cast: toward zero.
    let fine: Vec<(i64, i64)> = xy
        .chunks_exact(2)
        .map(|v| ((s * v[0] + 0.5) as i64, (s * v[1] + 0.5) as i64))
        .collect();
    // The outline on the fine grid, vertex to vertex, one point per fine step along the longer axis.
    let mut outline: Vec<(i64, i64)> = Vec::new();
    for j in 0..fine.len() {
        let (x0, y0) = fine[j];
        let (x1, y1) = fine[(j + 1) % fine.len()];
        let (dx, dy) = ((x1 - x0).abs(), (y1 - y0).abs());
        if dx == 0 && dy == 0 {
            outline.push((x0, y0));
            continue;
        }
        // Stepped from the lower end so that both directions of an edge give the same points.
        let flip = (dx >= dy && x0 > x1) || (dx < dy && y0 > y1);
        let ((xs, ys), (xe, ye)) = if flip {
            ((x1, y1), (x0, y0))
        } else {
            ((x0, y0), (x1, y1))
        };
        if dx >= dy {
            let slope = (ye - ys) as f64 / dx as f64;
            for d in 0..=dx {
                let t = if flip { dx - d } else { d };
                outline.push((t + xs, (ys as f64 + slope * t as f64 + 0.5) as i64));
            }
        } else {
            let slope = (xe - xs) as f64 / dy as f64;
            for d in 0..=dy {
                let t = if flip { dy - d } else { d };
                outline.push(((xs as f64 + slope * t as f64 + 0.5) as i64, t + ys));
            }
        }
    }
    // Crossings of the pixel columns' centre lines: (column, first row below the crossing).
    let (w, h) = (i64::from(width), i64::from(height));
    let mut toggles: Vec<u64> = Vec::new();
    for pair in outline.windows(2) {
        let ((u0, v0), (u1, v1)) = (pair[0], pair[1]);
        if u1 == u0 {
            continue;
        }
        let column = ((if u1 < u0 { u1 } else { u1 - 1 }) as f64 + 0.5) / s - 0.5;
        if column.floor() != column || column < 0.0 || column > (w - 1) as f64 {
            continue;
        }
        let row = ((v0.min(v1) as f64 + 0.5) / s - 0.5)
            .clamp(0.0, h as f64)
            .ceil();
        toggles.push(column as u64 * h as u64 + row as u64);
    }
    toggles.push((w * h) as u64);
    toggles.sort_unstable();
    // Toggle positions to run lengths; two toggles at one position cancel (their run is empty).
    let mut runs: Vec<u32> = Vec::with_capacity(toggles.len());
    let mut previous = 0u64;
    let mut pending_merge = false;
    for t in toggles {
        let run = (t - previous) as u32;
        previous = t;
        if pending_merge {
            if let Some(last) = runs.last_mut() {
                *last += run;
            }
            pending_merge = false;
        } else if run == 0 && !runs.is_empty() {
            pending_merge = true;
        } else {
            runs.push(run);
        }
    }
    runs
}

/// One detection of the file, mapped to an sdfest category.
#[derive(Debug, Clone, PartialEq)]
pub struct CocoDetection {
    /// sdfest category.
    pub category: String,
    /// Confidence in [0, 1] (1 for dataset annotations, which have none).
    pub score: f32,
    /// The mask.
    pub segmentation: Segmentation,
    /// 0-based position of the annotation or result in the file, for error messages.
    pub index: usize,
}

/// How an image of the file names its frame.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum ImageKey {
    /// The file name's stem (dataset images; string image ids of a results list).
    Stem(String),
    /// A numeric image id of a bare results list (Ultralytics writes the stem as a number).
    Number(u64),
}

impl std::fmt::Display for ImageKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ImageKey::Stem(s) => write!(f, "'{s}'"),
            ImageKey::Number(n) => write!(f, "{n}"),
        }
    }
}

/// What was read, kept and left out of a COCO file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CocoStats {
    /// Annotations or results in the file.
    pub detections: usize,
    /// Kept: mapped category, score at least the threshold, not a crowd region.
    pub kept: usize,
    /// Ignored because their category is not in the map: count per detector category name.
    pub unmapped: BTreeMap<String, usize>,
    /// Ignored because they scored below the threshold.
    pub below_score: usize,
    /// Ignored crowd regions (`iscrowd: 1`: many objects in one mask).
    pub crowd: usize,
}

/// The detections of a COCO file, by image.
#[derive(Debug, Clone)]
pub struct CocoDetections {
    path: PathBuf,
    images: BTreeMap<ImageKey, (String, Vec<CocoDetection>)>,
    stats: CocoStats,
    min_score: f32,
}

fn field<'a>(v: &'a Value, name: &str, what: &str) -> Result<&'a Value, String> {
    v.get(name).ok_or_else(|| format!("{what} has no '{name}'"))
}

fn as_u64(v: &Value, what: &str) -> Result<u64, String> {
    v.as_u64()
        .ok_or_else(|| format!("{what} must be a non-negative integer, got {v}"))
}

fn file_stem(name: &str) -> String {
    Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn parse_segmentation(v: &Value, what: &str) -> Result<Segmentation, String> {
    match v {
        Value::Object(_) => {
            let size = field(v, "size", what)?;
            let [h, w] = size
                .as_array()
                .map(Vec::as_slice)
                .and_then(|s| match s {
                    [h, w] => Some([h.as_u64()?, w.as_u64()?]),
                    _ => None,
                })
                .ok_or_else(|| format!("{what}: 'size' must be [height, width], got {size}"))?;
            let (height, width) = match (u32::try_from(h), u32::try_from(w)) {
                (Ok(h), Ok(w)) if h > 0 && w > 0 => (h, w),
                _ => return Err(format!("{what}: 'size' [{h}, {w}] is not an image size")),
            };
            let counts = match field(v, "counts", what)? {
                Value::String(s) => {
                    decode_compressed_counts(s).map_err(|e| format!("{what}: {e}"))?
                }
                Value::Array(a) => a
                    .iter()
                    .map(|c| {
                        c.as_u64()
                            .and_then(|c| u32::try_from(c).ok())
                            .ok_or_else(|| format!("{what}: RLE count {c} is not a pixel count"))
                    })
                    .collect::<Result<_, _>>()?,
                other => {
                    return Err(format!(
                        "{what}: 'counts' must be a string (compressed RLE) or a list of integers, got {other}"
                    ));
                }
            };
            let total: u64 = counts.iter().map(|&c| u64::from(c)).sum();
            let pixels = u64::from(height) * u64::from(width);
            if total != pixels {
                return Err(format!(
                    "{what}: RLE counts cover {total} pixels but 'size' [{height}, {width}] has {pixels}"
                ));
            }
            Ok(Segmentation::Rle {
                height,
                width,
                counts,
            })
        }
        Value::Array(parts) => {
            let parts = parts
                .iter()
                .map(|p| {
                    p.as_array()
                        .and_then(|c| c.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
                        .ok_or_else(|| {
                            format!("{what}: a polygon must be a list of numbers x0, y0, x1, y1, …")
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            if parts.is_empty() {
                return Err(format!("{what}: no polygon"));
            }
            Ok(Segmentation::Polygons(parts))
        }
        other => Err(format!(
            "{what}: 'segmentation' must be an RLE object or a list of polygons, got {}",
            kind(other)
        )),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

impl CocoDetections {
    /// Reads a COCO dataset or results file. Detections whose category `categories` does not map, that
    /// score below `min_score`, or that are crowd regions are left out and counted in [`Self::stats`].
    pub fn read(
        path: &Path,
        categories: &CategoryMap,
        min_score: f32,
    ) -> Result<Self, SequenceError> {
        let text = std::fs::read_to_string(path).map_err(|e| SequenceError::io("read", path, e))?;
        let json: Value = serde_json::from_str(&text)
            .map_err(|e| SequenceError::bad_file(path, format!("not JSON: {e}")))?;
        Self::from_json(path, &json, categories, min_score)
            .map_err(|reason| SequenceError::bad_file(path, reason))
    }

    fn from_json(
        path: &Path,
        json: &Value,
        categories: &CategoryMap,
        min_score: f32,
    ) -> Result<Self, String> {
        // Every listed image is known to have been looked at, even with no detection in it.
        let mut images: BTreeMap<ImageKey, (String, Vec<CocoDetection>)> = BTreeMap::new();
        // image id → key, and category id → name.
        let (image_keys, names, list): (
            Option<HashMap<String, ImageKey>>,
            HashMap<u64, String>,
            _,
        ) = match json {
            Value::Array(list) => (
                None,
                COCO_CATEGORIES
                    .iter()
                    .map(|&(id, n)| (id, n.to_string()))
                    .collect(),
                list,
            ),
            Value::Object(_) => {
                let listed = field(json, "images", "the dataset")?
                    .as_array()
                    .ok_or("'images' must be a list")?;
                let mut keys = HashMap::new();
                for (k, image) in listed.iter().enumerate() {
                    let what = format!("images[{k}]");
                    let id = field(image, "id", &what)?;
                    let name = field(image, "file_name", &what)?
                        .as_str()
                        .ok_or_else(|| format!("{what}: 'file_name' must be a string"))?;
                    let key = ImageKey::Stem(file_stem(name));
                    if keys.insert(id.to_string(), key.clone()).is_some() {
                        return Err(format!("{what}: image id {id} appears twice"));
                    }
                    images
                        .entry(key)
                        .or_insert_with(|| (name.to_string(), Vec::new()));
                }
                let mut names = HashMap::new();
                for (k, c) in field(json, "categories", "the dataset")?
                    .as_array()
                    .ok_or("'categories' must be a list")?
                    .iter()
                    .enumerate()
                {
                    let what = format!("categories[{k}]");
                    let id = as_u64(field(c, "id", &what)?, &format!("{what}.id"))?;
                    let name = field(c, "name", &what)?
                        .as_str()
                        .ok_or_else(|| format!("{what}: 'name' must be a string"))?;
                    names.insert(id, name.to_string());
                }
                let list = match json.get("annotations") {
                    Some(Value::Array(a)) => a,
                    Some(_) => return Err("'annotations' must be a list".into()),
                    None => {
                        return Err(
                            "the dataset has no 'annotations' (a results file is a bare list)"
                                .into(),
                        );
                    }
                };
                (Some(keys), names, list)
            }
            other => {
                return Err(format!(
                    "expected a COCO dataset (an object with 'images', 'categories', 'annotations') or a results list, got {}",
                    kind(other)
                ));
            }
        };
        let mut stats = CocoStats {
            detections: list.len(),
            ..CocoStats::default()
        };
        let entry_kind = if image_keys.is_some() {
            "annotations"
        } else {
            "results"
        };
        for (index, a) in list.iter().enumerate() {
            let what = format!("{entry_kind}[{index}]");
            let image_id = field(a, "image_id", &what)?;
            let key = match &image_keys {
                Some(keys) => keys
                    .get(&image_id.to_string())
                    .cloned()
                    .ok_or_else(|| format!("{what}: image_id {image_id} is not in 'images'"))?,
                None => match image_id {
                    Value::Number(_) => {
                        ImageKey::Number(as_u64(image_id, &format!("{what}.image_id"))?)
                    }
                    Value::String(s) => ImageKey::Stem(file_stem(s)),
                    other => {
                        return Err(format!(
                            "{what}: image_id must be a number or a file name, got {other}"
                        ));
                    }
                },
            };
            let category_id = as_u64(
                field(a, "category_id", &what)?,
                &format!("{what}.category_id"),
            )?;
            let name = names.get(&category_id).ok_or_else(|| {
                format!("{what}: category_id {category_id} is not in 'categories'")
            })?;
            let score = match a.get("score") {
                None => 1.0,
                Some(s) => s
                    .as_f64()
                    .filter(|s| (0.0..=1.0).contains(s))
                    .ok_or_else(|| format!("{what}: score must be a number in [0, 1], got {s}"))?
                    as f32,
            };
            let segmentation = parse_segmentation(field(a, "segmentation", &what)?, &what)?;
            let image_name = match &key {
                ImageKey::Stem(s) => s.clone(),
                ImageKey::Number(n) => n.to_string(),
            };
            let slot = images
                .entry(key)
                .or_insert_with(|| (image_name, Vec::new()));
            if a.get("iscrowd").and_then(Value::as_u64) == Some(1) {
                stats.crowd += 1;
                continue;
            }
            let Some(category) = categories.get(name) else {
                *stats.unmapped.entry(name.clone()).or_default() += 1;
                continue;
            };
            if score < min_score {
                stats.below_score += 1;
                continue;
            }
            stats.kept += 1;
            slot.1.push(CocoDetection {
                category: category.to_string(),
                score,
                segmentation,
                index,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            images,
            stats,
            min_score,
        })
    }

    /// What was read and left out.
    pub fn stats(&self) -> &CocoStats {
        &self.stats
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Images in the file.
    pub fn image_count(&self) -> usize {
        self.images.len()
    }

    /// Wraps `source` so that its frames carry this file's masks instead of their own. Images are matched
    /// to frames by file stem (a dataset image's `file_name` without folder and extension against the
    /// stems of each frame's depth and color files; a results list's numeric `image_id` against numeric
    /// stems); in a recording without image files (MCAP) an image's trailing digits are the 0-based frame
    /// number. An image that matches no frame, or more than one, is an error; frames without an image
    /// get no detections (and a warning).
    pub fn attach(
        self,
        source: Box<dyn FrameSource>,
    ) -> Result<Box<dyn FrameSource>, SequenceError> {
        let mut by_stem: HashMap<String, Vec<usize>> = HashMap::new();
        let mut by_number: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut has_files = false;
        for i in 0..source.len() {
            let mut stems: Vec<String> = source
                .image_files(i)
                .iter()
                .map(|p| file_stem(&p.to_string_lossy()))
                .collect();
            stems.sort();
            stems.dedup();
            has_files |= !stems.is_empty();
            for stem in stems {
                if let Ok(n) = stem.parse::<u64>() {
                    by_number.entry(n).or_default().push(i);
                }
                by_stem.entry(stem).or_default().push(i);
            }
        }
        let describe_rule = if has_files {
            "images are matched to frames by the stem of their file name (folder and extension dropped) against the frames' depth and color files"
        } else {
            "the recording has no image files, so an image's trailing digits are taken as its 0-based frame number"
        };
        let mut per_frame: BTreeMap<usize, Vec<CocoDetection>> = BTreeMap::new();
        for (key, (name, detections)) in self.images {
            let candidates: Vec<usize> = if has_files {
                match &key {
                    ImageKey::Stem(s) => by_stem.get(s).cloned().unwrap_or_default(),
                    ImageKey::Number(n) => by_number.get(n).cloned().unwrap_or_default(),
                }
            } else {
                let digits: String = match &key {
                    ImageKey::Stem(s) => s
                        .chars()
                        .rev()
                        .take_while(char::is_ascii_digit)
                        .collect::<Vec<_>>()
                        .into_iter()
                        .rev()
                        .collect(),
                    ImageKey::Number(n) => n.to_string(),
                };
                digits
                    .parse::<usize>()
                    .ok()
                    .filter(|&i| i < source.len())
                    .into_iter()
                    .collect()
            };
            match candidates[..] {
                [frame] => {
                    if per_frame.insert(frame, detections).is_some() {
                        return Err(SequenceError::bad_file(
                            &self.path,
                            format!(
                                "image {key} ('{name}') matches frame {frame}, which another image already matched"
                            ),
                        ));
                    }
                }
                [] => {
                    return Err(SequenceError::bad_file(
                        &self.path,
                        format!(
                            "image {key} ('{name}') matches no frame of {} ({} frames; {describe_rule})",
                            source.path().display(),
                            source.len()
                        ),
                    ));
                }
                _ => {
                    return Err(SequenceError::bad_file(
                        &self.path,
                        format!(
                            "image {key} ('{name}') matches {} frames ({}) of {}",
                            candidates.len(),
                            first_frames(&candidates),
                            source.path().display()
                        ),
                    ));
                }
            }
        }
        let missing: Vec<usize> = (0..source.len())
            .filter(|i| !per_frame.contains_key(i))
            .collect();
        let mut warnings = Vec::new();
        if !missing.is_empty() {
            warnings.push(format!(
                "{}: {} of {} frames have no image in the file (frames {}): no detections there",
                self.path.display(),
                missing.len(),
                source.len(),
                first_frames(&missing)
            ));
        }
        let s = &self.stats;
        if !s.unmapped.is_empty() {
            let names: Vec<String> = s
                .unmapped
                .iter()
                .map(|(n, c)| format!("{n} ×{c}"))
                .collect();
            warnings.push(format!(
                "{}: {} detections of categories without an sdfest category ignored ({}; --category-map maps them)",
                self.path.display(),
                s.unmapped.values().sum::<usize>(),
                names.join(", ")
            ));
        }
        if s.below_score > 0 {
            warnings.push(format!(
                "{}: {} detections scoring below {} ignored",
                self.path.display(),
                s.below_score,
                self.min_score
            ));
        }
        if s.crowd > 0 {
            warnings.push(format!(
                "{}: {} crowd regions (iscrowd 1) ignored",
                self.path.display(),
                s.crowd
            ));
        }
        Ok(Box::new(WithCocoMasks {
            inner: source,
            path: self.path,
            per_frame,
            stats: self.stats,
            warnings,
        }))
    }
}

/// A [`FrameSource`] whose frames carry a COCO file's masks.
struct WithCocoMasks {
    inner: Box<dyn FrameSource>,
    path: PathBuf,
    per_frame: BTreeMap<usize, Vec<CocoDetection>>,
    stats: CocoStats,
    warnings: Vec<String>,
}

impl WithCocoMasks {
    /// The label image of frame `i`: instances painted from the lowest score up, so that where masks
    /// overlap the highest-scoring one keeps the pixel (the earlier one in the file on a tie).
    fn masks(&self, i: usize, frame: &Frame) -> Result<InstanceMasks, SequenceError> {
        let (w, h) = (frame.depth.width, frame.depth.height);
        let mut labels = LabelImage {
            width: w,
            height: h,
            data: vec![0; w as usize * h as usize],
        };
        let detections = self.per_frame.get(&i).map(Vec::as_slice).unwrap_or(&[]);
        if detections.len() >= usize::from(u16::MAX) {
            return Err(SequenceError::BadFrame {
                path: self.path.clone(),
                frame: i,
                reason: format!(
                    "{} detections in one frame, more than a 16-bit label image holds",
                    detections.len()
                ),
            });
        }
        let mut order: Vec<usize> = (0..detections.len()).collect();
        order.sort_by(|&a, &b| {
            detections[a]
                .score
                .total_cmp(&detections[b].score)
                .then(b.cmp(&a))
        });
        for k in order {
            let d = &detections[k];
            let mask = d
                .segmentation
                .decode(w, h)
                .map_err(|reason| SequenceError::BadFrame {
                    path: self.path.clone(),
                    frame: i,
                    reason: format!("detection {} of the COCO file: {reason}", d.index),
                })?;
            let label = k as u16 + 1;
            for (l, m) in labels.data.iter_mut().zip(mask) {
                if m {
                    *l = label;
                }
            }
        }
        // An instance whose every pixel went to higher-scoring ones is no detection any more.
        let present = labels.labels();
        let instances = detections
            .iter()
            .enumerate()
            .map(|(k, d)| Instance {
                label: k as u16 + 1,
                category: d.category.clone(),
                score: d.score,
                track_id: None,
            })
            .filter(|inst| present.contains(&inst.label))
            .collect();
        Ok(InstanceMasks { labels, instances })
    }
}

impl FrameSource for WithCocoMasks {
    fn format(&self) -> SequenceFormat {
        self.inner.format()
    }
    fn path(&self) -> &Path {
        self.inner.path()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn meta(&self, i: usize) -> FrameMeta {
        self.inner.meta(i)
    }
    fn image_files(&self, i: usize) -> Vec<PathBuf> {
        self.inner.image_files(i)
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        let mut frame = self.inner.load(i)?;
        frame.masks = Some(self.masks(i, &frame)?);
        Ok(frame)
    }
    fn describe(&self) -> Vec<String> {
        let mut lines = self.inner.describe();
        let s = &self.stats;
        lines.push(format!(
            "masks from {}: {} of {} detections kept on {} frames (recorded masks replaced)",
            self.path.display(),
            s.kept,
            s.detections,
            self.per_frame.len()
        ));
        lines
    }
    fn warnings(&self) -> Vec<String> {
        let mut w = self.inner.warnings();
        w.extend(self.warnings.iter().cloned());
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compressed_counts_of_a_known_mask() {
        // pycocotools encodes the 3x2 mask [[0,1],[1,1],[0,0]] (column-major 0,1,0, 1,1,0) as "11110":
        // runs 1,1,1,2,1, the last two as differences to the runs two back.
        let counts = decode_compressed_counts("11110").unwrap();
        assert_eq!(counts, vec![1, 1, 1, 2, 1]);
    }

    #[test]
    fn bad_characters_and_negative_counts_are_errors() {
        assert!(decode_compressed_counts("1\u{7f}").is_err());
        // 'P' is group 0x20 (continue) with nothing after it.
        assert!(decode_compressed_counts("P").is_err());
        // '@' is 0x10: the sign bit alone, -16.
        assert!(decode_compressed_counts("@").is_err());
    }

    #[test]
    fn the_category_table_has_coco_s_80_distinct_ids() {
        let ids: std::collections::BTreeSet<u64> = COCO_CATEGORIES.iter().map(|c| c.0).collect();
        assert_eq!(ids.len(), 80);
        assert_eq!(
            COCO_CATEGORIES.iter().find(|c| c.1 == "cup").map(|c| c.0),
            Some(47)
        );
    }
}
