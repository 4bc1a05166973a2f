//! Association on the shipped synthetic sequence: every ground-truth object gets exactly one track and no
//! track mixes two objects, with the per-frame labels scrambled so only geometry can link the views.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use sdfest::io::{ReadOptions, Sequence};
use sdfest::segment::{FrameDetections, from_masks};
use sdfest::track::{TrackerSettings, associate};

fn sample() -> Sequence {
    Sequence::open(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop"),
        &ReadOptions::default(),
    )
    .unwrap()
}

/// A label permutation that differs per frame.
fn scramble(label: u16, frame: usize) -> u16 {
    ((label as usize * 7 + frame * 13) % 97 + 1) as u16
}

#[test]
fn recorded_masks_with_scrambled_labels_give_one_track_per_object() {
    let seq = sample();
    let mut frames = Vec::new();
    let mut truth: BTreeMap<(usize, u16), u16> = BTreeMap::new();
    for i in 0..seq.len() {
        let frame = seq.frame(i).unwrap();
        let mut dets: FrameDetections = from_masks(&frame).unwrap();
        for l in dets.labels.data.iter_mut() {
            if *l != 0 {
                let s = scramble(*l, i);
                truth.insert((i, s), *l);
                *l = s;
            }
        }
        for d in dets.detections.iter_mut() {
            d.label = scramble(d.label, i);
        }
        frames.push((frame, dets));
    }
    let tracks = associate(&frames, &TrackerSettings::default());
    let mut objects_seen = BTreeSet::new();
    for t in &tracks {
        let ids: BTreeSet<u16> = t.views.iter().map(|v| truth[&(v.frame, v.label)]).collect();
        assert_eq!(ids.len(), 1, "track {} mixes objects {ids:?}", t.id);
        let id = *ids.iter().next().unwrap();
        assert!(objects_seen.insert(id), "object {id} has two tracks");
    }
    assert_eq!(
        objects_seen.len(),
        4,
        "every object gets a track: {objects_seen:?}"
    );
}
