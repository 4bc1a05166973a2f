//! A buffer of `/tf` and `/tf_static` transforms, looked up like tf2: each frame has one parent, static
//! edges hold at all times, dynamic edges are interpolated (linear translation, slerp rotation) between
//! their samples and not extrapolated beyond [`EXTRAPOLATION_TOLERANCE_NS`].

use std::collections::HashMap;

use nalgebra::Isometry3;

use crate::geometry::pose::interpolate_isometry;

/// How far past the first or last sample of a dynamic edge a lookup still uses that sample (1 ms):
/// absorbs rounding of stamps, never a real extrapolation.
pub const EXTRAPOLATION_TOLERANCE_NS: i64 = 1_000_000;

/// Transform of a child frame in its parent frame.
#[derive(Debug, Clone)]
enum EdgeKind {
    /// `/tf_static`: valid at all times.
    Static(Isometry3<f64>),
    /// `/tf`: `(stamp_ns, parent_from_child)` samples, sorted by stamp after [`TfBuffer::finalize`].
    Dynamic(Vec<(i64, Isometry3<f64>)>),
}

#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    kind: EdgeKind,
}

/// Why a lookup failed although the frames exist.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TfError {
    /// A frame is published with two parents, or on both `/tf` and `/tf_static`.
    #[error("{0}")]
    Conflict(String),
}

/// The transform tree of a recording.
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    /// Edges by child frame.
    edges: HashMap<String, Edge>,
    /// Child frames whose edge is ambiguous, with the reason.
    conflicts: HashMap<String, String>,
}

/// tf2 ignores a leading slash (a ROS 1 habit).
fn normalize(frame: &str) -> &str {
    frame.strip_prefix('/').unwrap_or(frame)
}

impl TfBuffer {
    /// Whether no transform was added.
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// Adds `parent_from_child`, from `/tf_static` when `is_static` (a later static transform of the same
    /// child replaces the earlier one, as in tf2) or else a `/tf` sample at `stamp_ns`.
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: i64,
        parent_from_child: Isometry3<f64>,
        is_static: bool,
    ) {
        let (parent, child) = (normalize(parent).to_owned(), normalize(child).to_owned());
        if self.conflicts.contains_key(&child) {
            return;
        }
        let conflict = match self.edges.get_mut(&child) {
            None => {
                let kind = if is_static {
                    EdgeKind::Static(parent_from_child)
                } else {
                    EdgeKind::Dynamic(vec![(stamp_ns, parent_from_child)])
                };
                self.edges.insert(child, Edge { parent, kind });
                return;
            }
            Some(edge) => match (&mut edge.kind, is_static) {
                (EdgeKind::Static(t), true) => {
                    edge.parent = parent;
                    *t = parent_from_child;
                    return;
                }
                (EdgeKind::Dynamic(samples), false) if edge.parent == parent => {
                    samples.push((stamp_ns, parent_from_child));
                    return;
                }
                (EdgeKind::Dynamic(_), false) => {
                    format!(
                        "frame '{child}' is published on /tf with parents '{}' and '{parent}'",
                        edge.parent
                    )
                }
                _ => format!("frame '{child}' is published on both /tf and /tf_static"),
            },
        };
        self.edges.remove(&child);
        self.conflicts.insert(child, conflict);
    }

    /// Sorts the dynamic samples by time; call once after the last insert. An edge whose samples cannot
    /// be ordered in time (several samples, all with one stamp, as a recorder without clock writes them)
    /// becomes a conflict, so lookups through it fail with that reason instead of using any one sample.
    pub fn finalize(&mut self) {
        let mut unordered = Vec::new();
        for (child, edge) in &self.edges {
            if let EdgeKind::Dynamic(samples) = &edge.kind
                && samples.len() > 1
                && samples.iter().all(|s| s.0 == samples[0].0)
            {
                unordered.push((
                    child.clone(),
                    format!(
                        "frame '{child}': {} /tf samples all have the stamp {} ns, so they cannot be \
                         interpolated in time",
                        samples.len(),
                        samples[0].0
                    ),
                ));
            }
        }
        for (child, reason) in unordered {
            self.edges.remove(&child);
            self.conflicts.insert(child, reason);
        }
        for edge in self.edges.values_mut() {
            if let EdgeKind::Dynamic(samples) = &mut edge.kind {
                // Stable sort, then keep the last of equal stamps (the latest published value).
                samples.sort_by_key(|s| s.0);
                let mut deduped: Vec<(i64, Isometry3<f64>)> = Vec::with_capacity(samples.len());
                for s in samples.drain(..) {
                    match deduped.last_mut() {
                        Some(last) if last.0 == s.0 => *last = s,
                        _ => deduped.push(s),
                    }
                }
                *samples = deduped;
            }
        }
    }

    /// Whether `frame` appears in the tree (as a child or a parent).
    pub fn has_frame(&self, frame: &str) -> bool {
        let frame = normalize(frame);
        self.edges.contains_key(frame)
            || self.conflicts.contains_key(frame)
            || self.edges.values().any(|e| e.parent == frame)
    }

    /// The chain of frames from `frame` up to its root, `frame` first; errors on a conflicted edge and on
    /// a cycle (a frame that is its own ancestor: no tree, so no pose can be trusted).
    fn chain(&self, frame: &str) -> Result<Vec<String>, TfError> {
        let mut chain = vec![normalize(frame).to_owned()];
        while let Some(current) = chain.last() {
            if let Some(reason) = self.conflicts.get(current) {
                return Err(TfError::Conflict(reason.clone()));
            }
            let Some(edge) = self.edges.get(current) else {
                break;
            };
            if chain.contains(&edge.parent) {
                return Err(TfError::Conflict(format!(
                    "the /tf frames form a cycle: {} -> {}",
                    chain.join(" -> "),
                    edge.parent
                )));
            }
            chain.push(edge.parent.clone());
        }
        Ok(chain)
    }

    /// The root of the tree that contains `frame` (`frame` itself if it has no parent).
    pub fn root_of(&self, frame: &str) -> Result<String, TfError> {
        let chain = self.chain(frame)?;
        Ok(chain
            .last()
            .cloned()
            .unwrap_or_else(|| normalize(frame).to_owned()))
    }

    /// `parent_from_child` of one edge at `stamp_ns`; `None` outside a dynamic edge's time range.
    fn edge_at(&self, child: &str, stamp_ns: i64) -> Option<Isometry3<f64>> {
        let edge = self.edges.get(child)?;
        match &edge.kind {
            EdgeKind::Static(t) => Some(*t),
            EdgeKind::Dynamic(samples) => {
                let (first, last) = (samples.first()?, samples.last()?);
                if stamp_ns < first.0.saturating_sub(EXTRAPOLATION_TOLERANCE_NS)
                    || stamp_ns > last.0.saturating_add(EXTRAPOLATION_TOLERANCE_NS)
                {
                    return None;
                }
                // Index of the first sample at or after the stamp.
                let i = samples.partition_point(|s| s.0 < stamp_ns);
                match (
                    i.checked_sub(1).and_then(|j| samples.get(j)),
                    samples.get(i),
                ) {
                    (_, Some(after)) if after.0 == stamp_ns => Some(after.1),
                    (Some(before), Some(after)) => {
                        let t = (stamp_ns - before.0) as f64 / (after.0 - before.0) as f64;
                        Some(interpolate_isometry(&before.1, &after.1, t))
                    }
                    (Some(only), None) | (None, Some(only)) => Some(only.1),
                    (None, None) => None,
                }
            }
        }
    }

    /// `ancestor_from_frame` along `chain[..=up_to]` at `stamp_ns`.
    fn compose(&self, chain: &[String], up_to: usize, stamp_ns: i64) -> Option<Isometry3<f64>> {
        let mut ancestor_from_frame = Isometry3::identity();
        for child in chain.iter().take(up_to) {
            ancestor_from_frame = self.edge_at(child, stamp_ns)? * ancestor_from_frame;
        }
        Some(ancestor_from_frame)
    }

    /// `target_from_source` at `stamp_ns`: `Ok(None)` when the frames are not connected or a dynamic
    /// edge on the path has no sample near the stamp.
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        stamp_ns: i64,
    ) -> Result<Option<Isometry3<f64>>, TfError> {
        let source_chain = self.chain(source)?;
        let target_chain = self.chain(target)?;
        // Lowest common ancestor: the first frame of the source chain that is on the target chain.
        let Some((i_source, i_target)) = source_chain
            .iter()
            .enumerate()
            .find_map(|(i, f)| target_chain.iter().position(|g| g == f).map(|j| (i, j)))
        else {
            return Ok(None);
        };
        let Some(ancestor_from_source) = self.compose(&source_chain, i_source, stamp_ns) else {
            return Ok(None);
        };
        let Some(ancestor_from_target) = self.compose(&target_chain, i_target, stamp_ns) else {
            return Ok(None);
        };
        Ok(Some(ancestor_from_target.inverse() * ancestor_from_source))
    }

    /// A one-line description of each tree: root and frames, with static/dynamic edge counts.
    pub fn describe(&self) -> Vec<String> {
        let mut roots: HashMap<String, Vec<String>> = HashMap::new();
        for child in self.edges.keys() {
            if let Ok(root) = self.root_of(child) {
                roots.entry(root).or_default().push(child.clone());
            }
        }
        let mut lines: Vec<String> = roots
            .into_iter()
            .map(|(root, mut children)| {
                children.sort();
                let parts: Vec<String> = children
                    .iter()
                    .filter_map(|c| self.edges.get(c).map(|e| (c, e)))
                    .map(|(c, e)| match &e.kind {
                        EdgeKind::Static(_) => format!("{} -> {c} (static)", e.parent),
                        EdgeKind::Dynamic(s) => {
                            format!("{} -> {c} ({} samples)", e.parent, s.len())
                        }
                    })
                    .collect();
                format!("tf tree rooted at '{root}': {}", parts.join(", "))
            })
            .collect();
        lines.sort();
        let mut conflicts: Vec<String> = self
            .conflicts
            .values()
            .map(|r| format!("tf conflict: {r}"))
            .collect();
        conflicts.sort();
        lines.extend(conflicts);
        lines
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;

    fn iso(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    /// Regression (#14): camera -> world as well as world -> camera gave objects 0.6 m off.
    #[test]
    fn a_cycle_is_an_error_not_a_shortened_chain() {
        let mut tf = TfBuffer::default();
        tf.insert("world", "base", 0, iso(0.0, 0.0), true);
        tf.insert("base", "cam", 0, iso(0.5, 0.0), true);
        tf.insert("cam", "world", 0, iso(0.1, 0.0), true);
        tf.finalize();
        let e = tf.root_of("cam").unwrap_err().to_string();
        assert!(e.contains("cycle"), "{e}");
        assert!(tf.lookup("world", "cam", 0).is_err());
    }

    /// Regression (#14): samples all stamped 0 were collapsed to the last one.
    #[test]
    fn samples_without_distinct_stamps_are_a_conflict() {
        let mut tf = TfBuffer::default();
        for k in 0..3 {
            tf.insert("world", "cam", 0, iso(k as f64, 0.0), false);
        }
        tf.finalize();
        let e = tf.lookup("world", "cam", 0).unwrap_err().to_string();
        assert!(e.contains("3 /tf samples all have the stamp 0 ns"), "{e}");
    }

    #[test]
    fn interpolates_and_composes() {
        let mut tf = TfBuffer::default();
        tf.insert("odom", "base", 1_000, iso(0.0, 0.0), false);
        tf.insert("odom", "base", 3_000, iso(2.0, 1.0), false);
        tf.insert("/base", "cam", 0, iso(0.5, 0.0), true);
        tf.finalize();
        assert_eq!(tf.root_of("cam").unwrap(), "odom");
        let t = tf.lookup("odom", "cam", 2_000).unwrap().unwrap();
        let expected = iso(1.0, 0.5) * iso(0.5, 0.0);
        assert!((t.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(t.rotation.angle_to(&expected.rotation) < 1e-12);
        // Inverse direction and sibling lookups.
        let inv = tf.lookup("cam", "odom", 2_000).unwrap().unwrap();
        assert!((inv * t).translation.vector.norm() < 1e-12);
        assert!(
            tf.lookup("cam", "cam", 2_000)
                .unwrap()
                .unwrap()
                .translation
                .vector
                .norm()
                < 1e-15
        );
        // No extrapolation.
        assert!(
            tf.lookup("odom", "cam", 3_000 + EXTRAPOLATION_TOLERANCE_NS + 1)
                .unwrap()
                .is_none()
        );
        assert!(
            tf.lookup("odom", "cam", 3_000 + EXTRAPOLATION_TOLERANCE_NS)
                .unwrap()
                .is_some()
        );
        assert!(tf.lookup("odom", "unknown", 2_000).unwrap().is_none());
    }

    #[test]
    fn conflicts_fail_only_lookups_through_them() {
        let mut tf = TfBuffer::default();
        tf.insert("a", "b", 0, iso(1.0, 0.0), false);
        tf.insert("c", "b", 1, iso(1.0, 0.0), false);
        tf.insert("x", "y", 0, iso(1.0, 0.0), true);
        tf.finalize();
        assert!(matches!(tf.lookup("a", "b", 0), Err(TfError::Conflict(_))));
        assert!(tf.lookup("x", "y", 5).unwrap().is_some());
        assert!(tf.describe().iter().any(|l| l.contains("conflict")));
    }
}
