//! The `scene.json` record of a map result ([`crate::records::scene`] holds the schema).

use super::{OBJECTS_DIR, object_name};
use crate::map::MapResult;
use crate::records::groundtruth::PoseRecord;
use crate::records::scene::{SCENE_SCHEMA, SCENE_VERSION, SceneFile, SceneObject};

/// The `scene.json` of a map result; `source` names the recording.
pub fn scene_file(result: &MapResult, source: &str) -> SceneFile {
    SceneFile {
        schema: SCENE_SCHEMA.into(),
        version: SCENE_VERSION,
        source: source.into(),
        frames: result.frames,
        up: result.support.map(|p| [p.normal.x, p.normal.y, p.normal.z]),
        support_plane: result.support.map(|p| crate::records::scene::PlaneRecord {
            normal: [p.normal.x, p.normal.y, p.normal.z],
            offset_m: p.offset,
        }),
        objects: result.objects.iter().map(scene_object).collect(),
        skipped: result.skipped.clone(),
        warnings: result.warnings.clone(),
        timings: result.timings,
    }
}

/// The visual meshes of a map result (object frame, metres) under the names its [`scene_file`] gives
/// them (`objects/<category>_<track>.obj`), for evaluating a result in memory
/// ([`crate::eval::scene::evaluate_scene_with`]).
pub fn object_meshes(
    result: &MapResult,
) -> std::collections::HashMap<String, crate::mesh::TriangleMesh> {
    result
        .objects
        .iter()
        .map(|o| (mesh_name(o), o.fit.mesh.clone()))
        .collect()
}

fn mesh_name(o: &crate::map::MappedObject) -> String {
    format!("{OBJECTS_DIR}/{}.obj", object_name(&o.category, o.track_id))
}

fn scene_object(o: &crate::map::MappedObject) -> SceneObject {
    let (lo, hi) = o.fit.mesh.bounds().unwrap_or_default();
    let e = hi - lo;
    SceneObject {
        track_id: o.track_id,
        category: o.category.clone(),
        world_from_object: PoseRecord::from_isometry(&o.fit.state.world_from_object.isometry),
        scale_m: o.fit.state.world_from_object.scale,
        latent: o.fit.state.latent.to_vec(),
        log_aspect: o.fit.state.log_aspect,
        extents_m: [e.x, e.y, e.z],
        mesh: Some(mesh_name(o)),
        score: o.fit.score,
        normalized_residual: o.fit.normalized_residual,
        category_residuals: o.category_residuals.clone(),
        class_probabilities: o.class_probabilities.clone(),
        views_used: o
            .fit
            .residuals
            .iter()
            .filter(|r| !r.dropped)
            .map(|r| r.frame)
            .collect(),
        residuals: o.fit.residuals.clone(),
        final_loss: o.fit.final_loss,
        support_gap_m: o.support_gap_m,
        init: o.fit.init.clone(),
        timings: o.fit.timings,
    }
}
