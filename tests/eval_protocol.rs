//! The evaluation protocols at a tiny size (the full-size runs are documented in the README): the
//! multi-view protocol of method §8 and map-then-evaluate over a synthetic sequence, with the mug model.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::models_with;

use sdfest::eval::protocol::{
    Ablation, SequenceProtocol, multiview, multiview_markdown, multiview_settings, sequences,
    sequences_markdown,
};
use sdfest::geometry::PinholeCamera;
use sdfest::synth::ShapeFamily;
use sdfest::synth::scene::SceneSpec;

#[test]
fn multiview_protocol_runs_and_more_views_do_not_hurt() {
    let (_d, reg) = models_with(&["mug"]);
    let rows = multiview("mug", 2, &[1, 3], &multiview_settings(), &reg, 0, &|| {}).unwrap();
    eprintln!("{}", multiview_markdown("mug", &rows));
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert_eq!(r.shapes, 2);
        assert_eq!(r.failures, 0, "{r:?}");
        // Shapes of a few centimetres reconstructed from exact depth: within a centimetre on average.
        assert!(r.chamfer_m < 0.01 && r.recall_1cm > 0.7, "{r:?}");
    }
    // The paper's numbers are printed beside ours for mugs.
    assert!(multiview_markdown("mug", &rows).contains("paper"));
    // Init only is worse than the optimized result (method §5.5 ablation).
    let init_only = multiview(
        "mug",
        2,
        &[3],
        &Ablation::InitOnly.apply(multiview_settings()),
        &reg,
        0,
        &|| {},
    )
    .unwrap();
    assert!(
        init_only[0].chamfer_m > rows[1].chamfer_m,
        "{init_only:?} vs {rows:?}"
    );
}

#[test]
fn sequence_protocol_maps_and_scores_a_scene() {
    let (_d, reg) = models_with(&["mug"]);
    let protocol = SequenceProtocol {
        seeds: vec![3],
        scene: SceneSpec {
            categories: vec![ShapeFamily::Mug],
            objects: 2,
            frames: 12,
            camera: PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5),
            ..SceneSpec::default()
        },
        points: 1000,
        keep: None,
        no_masks: false,
    };
    let results = sequences(
        &protocol,
        &sdfest::map::MapSettings::default(),
        &reg,
        &|| {},
    )
    .unwrap();
    let table = sequences_markdown(&results);
    eprintln!("{table}");
    assert_eq!(results.len(), 1);
    assert!(results[0].error.is_none(), "{:?}", results[0].error);
    let e = &results[0].evaluation;
    assert_eq!(e.matched.len() + e.missed.len(), 2);
    assert!(!e.matched.is_empty());
    assert!(table.contains("| all |"));
    // Every fitted object gets its free-space figures from the recording.
    assert_eq!(
        e.free_space.len(),
        e.matched.len() + e.false_positives.len()
    );
    assert!(
        e.free_space
            .iter()
            .all(|r| r.pixels > 0 && r.violation_m >= 0.0)
    );
    assert!(table.contains("fitted objects within 10 mm of observed free space"));
}
