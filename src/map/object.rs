//! Fitting one track: initialization from its views (SO(3)-grid probabilities or the network, best view),
//! the orientation hypotheses (stood up under the upright prior), the fit by the schedule of
//! [`super::schedule`], then the mesh and the residuals.

use std::time::Instant;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use super::fit_error::TrackFitError;
use super::models::CategoryModel;
use super::prototype_start::{align_position, free_space_violation, surface_samples};
use super::schedule::{
    CoarseToFine, FitSchedule, JointFit, best_hypothesis, coarse_to_fine, joint_fit,
    normalized_residual,
};
use super::{InitView, Initializer, MapSettings};
use crate::fit::optimize::{FitState, FitView, SceneConstraints};
use crate::geometry::opengl::flip_vector;
use crate::geometry::so3_grid::upright_prior;
use crate::geometry::{Similarity, So3Grid};
use crate::init::grid_search::{ViewEstimate, initialize_view};
use crate::init::network_init::network_view_estimate;
use crate::mesh::TriangleMesh;
use crate::records::scene::{InitRecord, ObjectTimings, ViewResidualRecord};
use crate::segment::Plane;
use crate::shape::{LATENT_SIZE, SdfGrid};
use crate::synth::mesh_sdf::NORMALIZED_EXTENT;

/// Concentration of the upright prior (method §5.2 prior; see `so3_grid::DEFAULT_UPRIGHT_KAPPA`).
pub const UPRIGHT_KAPPA: f64 = crate::geometry::so3_grid::DEFAULT_UPRIGHT_KAPPA;
/// Percentiles of the track points used for its size (robust to stray points), fraction.
pub const EXTENT_PERCENTILE: f64 = 0.02;
/// The scale estimated from the points is kept within this many prior standard deviations of the mean.
pub const SCALE_PRIOR_SIGMAS: f64 = 2.0;
pub use super::schedule::RESIDUAL_DISTANCE_M;
/// Iso level of the mesh, normalized SDF units (method §5.4).
pub use crate::mesh::MESH_ISO_LEVEL;

/// One observed view of a track, ready to fit.
#[derive(Debug, Clone)]
pub struct ObservedView {
    /// Frame index.
    pub frame: usize,
    /// Pose of the camera (OpenCV optical) in the world.
    pub world_from_camera: Isometry3<f64>,
    /// Masked depth, camera and points.
    pub fit: FitView,
}

/// The result of fitting one track with one category model.
#[derive(Debug, Clone)]
pub struct ObjectFit {
    /// Final pose, scale and latent.
    pub state: FitState,
    /// Decoded SDF of the final latent, normalized units.
    pub sdf: SdfGrid,
    /// Surface mesh (method §5.4, iso 0.02) in the object frame, metres.
    pub mesh: TriangleMesh,
    /// Residuals of every view (dropped ones marked).
    pub residuals: Vec<ViewResidualRecord>,
    /// Mean (1 − inlier fraction) of the kept views plus their mean |SDF| over [`RESIDUAL_DISTANCE_M`]:
    /// lower is better; compares categories.
    pub normalized_residual: f64,
    /// Mean inlier fraction of the kept views.
    pub score: f64,
    /// Weighted total loss of the last iteration.
    pub final_loss: f64,
    /// Initialization.
    pub init: InitRecord,
    /// Time spent.
    pub timings: ObjectTimings,
}

/// Prior standard deviations of the size within which a network's predicted scale is taken.
pub const NETWORK_SCALE_SIGMAS: f64 = 4.0;

/// The scales (half the SDF cube side, metres) a network prediction may take: the size prior ±
/// [`NETWORK_SCALE_SIGMAS`] σ, at least a quarter of the mean.
pub fn network_scale_range(extent_mean_m: f64, extent_std_m: f64) -> (f64, f64) {
    let prior = extent_mean_m / 2.0;
    (
        ((extent_mean_m - NETWORK_SCALE_SIGMAS * extent_std_m) / 2.0).max(prior * 0.25),
        (extent_mean_m + NETWORK_SCALE_SIGMAS * extent_std_m) / 2.0,
    )
}

/// Scale (half the SDF cube side, metres) from the spread of the observed points: the largest 2–98 %
/// percentile range along the principal axes fills `2 × NORMALIZED_EXTENT` of the cube; clamped to the
/// category prior ± [`SCALE_PRIOR_SIGMAS`] σ.
pub fn scale_from_points(points: &[Point3<f64>], extent_mean_m: f64, extent_std_m: f64) -> f64 {
    let prior = extent_mean_m / 2.0;
    let lo = ((extent_mean_m - SCALE_PRIOR_SIGMAS * extent_std_m) / 2.0).max(prior * 0.25);
    let hi = (extent_mean_m + SCALE_PRIOR_SIGMAS * extent_std_m) / 2.0;
    if points.len() < 10 {
        return prior;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let cov = points.iter().fold(nalgebra::Matrix3::zeros(), |a, p| {
        let d = p.coords - mean;
        a + d * d.transpose()
    }) / n;
    let eig = cov.symmetric_eigen();
    let mut largest: f64 = 0.0;
    for axis in eig.eigenvectors.column_iter() {
        let mut t: Vec<f64> = points
            .iter()
            .map(|p| (p.coords - mean).dot(&axis))
            .collect();
        t.sort_by(f64::total_cmp);
        let k = ((t.len() as f64 - 1.0) * EXTENT_PERCENTILE).round() as usize;
        largest = largest.max(t[t.len() - 1 - k] - t[k]);
    }
    (largest / 2.0 / NORMALIZED_EXTENT).clamp(lo, hi)
}

/// The most probable cells of a view, skipping cells that touch one already taken (non-maximum
/// suppression), at most `n`.
fn top_cells(estimate: &ViewEstimate, grid: &So3Grid, n: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..estimate.probabilities.len()).collect();
    order.sort_by(|a, b| estimate.probabilities[*b].total_cmp(&estimate.probabilities[*a]));
    let mut taken: Vec<usize> = Vec::new();
    for c in order {
        if taken.len() >= n {
            break;
        }
        if taken
            .iter()
            .all(|&t| t != c && !grid.neighbours(t).contains(&c))
        {
            taken.push(c);
        }
    }
    taken
}

/// Mean |SDF| (metres) of the points of all views against `sdf` placed at `world_from_object`.
fn multi_view_sdf_score(
    sdf: &SdfGrid,
    world_points: &[Point3<f64>],
    world_from_object: &Similarity,
) -> f64 {
    if world_points.is_empty() {
        return f64::INFINITY;
    }
    let s = world_from_object.scale;
    world_points
        .iter()
        .map(|p| {
            let o = world_from_object.inverse_transform_point(p);
            (sdf.sample_extrapolated(&o).value * s).abs()
        })
        .sum::<f64>()
        / world_points.len() as f64
}

/// Observed points (evenly strided) on which the latent prototypes are aligned and scored at most, so
/// that the choice costs a bounded number of SDF samples per hypothesis.
pub const PROTOTYPE_SCORE_POINTS: usize = 2048;

/// The latent prototype of `model` (its index) that starts the fit better than the seed's latent, with
/// the hypotheses aligned for it (same order); `None` when none does or the category has none. Each
/// candidate is placed at every hypothesis, aligned in position to the observed points (world frame,
/// [`align_position`]) and judged by their clipped mean |SDF| plus how deep its surface lies in what the
/// views saw through or below the support ([`free_space_violation`]); a candidate's score is that of its
/// best hypothesis.
fn best_prototype(
    model: &CategoryModel,
    seed_latent: &[f32; LATENT_SIZE],
    hypotheses: &[Similarity],
    world_points: &[Point3<f64>],
    fit_views: &[FitView],
    scene: &SceneConstraints,
    settings: &MapSettings,
) -> Result<Option<(usize, Vec<Similarity>)>, TrackFitError> {
    if model.prototypes.is_empty() || hypotheses.is_empty() {
        return Ok(None);
    }
    let stride = world_points.len().div_ceil(PROTOTYPE_SCORE_POINTS).max(1);
    let points: Vec<Point3<f64>> = world_points.iter().step_by(stride).copied().collect();
    let judged = |shape: &SdfGrid| -> (f64, Vec<Similarity>) {
        let samples = surface_samples(shape, settings.fit.support_level);
        let mut best = f64::INFINITY;
        let mut poses = Vec::with_capacity(hypotheses.len());
        for h in hypotheses {
            let (score, pose) =
                judge_start(shape, &samples, &points, h, fit_views, scene, settings);
            best = best.min(score);
            poses.push(pose);
        }
        (best, poses)
    };
    let decoded;
    let seed_shape = if seed_latent.iter().all(|v| *v == 0.0) {
        &model.mean_shape
    } else {
        decoded = model.decoder.forward(seed_latent)?;
        &decoded
    };
    let mut best_score = judged(seed_shape).0;
    let mut best = None;
    for (k, shape) in model.prototype_shapes()?.iter().enumerate() {
        let (score, poses) = judged(shape);
        if score < best_score {
            best_score = score;
            best = Some((k, poses));
        }
    }
    Ok(best)
}

/// A candidate start's score and aligned pose: `shape` placed at `start`, aligned in position to `points`
/// (world frame, [`align_position`]), scored by their clipped mean |SDF| plus how deep its `samples`
/// (surface vertices, normalized frame) lie in what the views saw through or below the support.
fn judge_start(
    shape: &SdfGrid,
    samples: &[Point3<f64>],
    points: &[Point3<f64>],
    start: &Similarity,
    fit_views: &[FitView],
    scene: &SceneConstraints,
    settings: &MapSettings,
) -> (f64, Similarity) {
    let (distance, pose) = align_position(shape, points, start);
    let seen_through = free_space_violation(
        samples,
        &pose,
        fit_views,
        scene.support.as_ref(),
        settings.fit.free_space_margin,
    );
    (distance + seen_through, pose)
}

/// Prototypes a network track adds to its starts at most, the best first by the score of [`best_prototype`]
/// (8: every shipped prototype; keeping the best 2 lost on the sequence protocol, 5° 1 cm 0.88 -> 0.85, and
/// the best 4 on the development set, 0.88 -> 0.83 and free space 48 -> 45 of 48).
pub const PROTOTYPE_HALVING_STARTS: usize = 8;

/// The best [`PROTOTYPE_HALVING_STARTS`] prototypes of `model` as starting states: each latent at the
/// first of `hypotheses`, aligned in position to the observed points (world frame), ranked by the clipped
/// |SDF| of the points plus how deep the surface lies in observed free space or below the support. Empty
/// without prototypes or hypotheses.
fn prototype_starts(
    model: &CategoryModel,
    hypotheses: &[FitState],
    world_points: &[Point3<f64>],
    fit_views: &[FitView],
    scene: &SceneConstraints,
    settings: &MapSettings,
) -> Result<Vec<FitState>, TrackFitError> {
    let Some(first) = hypotheses.first() else {
        return Ok(Vec::new());
    };
    if model.prototypes.is_empty() {
        return Ok(Vec::new());
    }
    let stride = world_points.len().div_ceil(PROTOTYPE_SCORE_POINTS).max(1);
    let points: Vec<Point3<f64>> = world_points.iter().step_by(stride).copied().collect();
    let mut scored: Vec<(f64, FitState)> = model
        .prototype_shapes()?
        .iter()
        .zip(&model.prototypes)
        .map(|(shape, latent)| {
            let samples = surface_samples(shape, settings.fit.support_level);
            let (score, pose) = judge_start(
                shape,
                &samples,
                &points,
                &first.world_from_object,
                fit_views,
                scene,
                settings,
            );
            (score, FitState::new(pose, *latent))
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(scored
        .into_iter()
        .take(PROTOTYPE_HALVING_STARTS)
        .map(|(_, s)| s)
        .collect())
}

/// The fit's starting states: every pose with `latent`.
fn starts(poses: &[Similarity], latent: [f32; LATENT_SIZE]) -> Vec<FitState> {
    poses.iter().map(|p| FitState::new(*p, latent)).collect()
}

/// One view's initialization: its index among the track's views and the estimate.
type IndexedEstimate = (usize, ViewEstimate);

/// Fits one track's views with one category model: per-view initialization, the seed view, orientation
/// hypotheses (each refined by a short fit), the joint fit over all views, outlier views dropped and the
/// rest refined, then the mesh and the residuals. `up` (world frame) applies the upright prior; `support`
/// (world frame, normal up) is the plane the object rests on, which it may not cross and should touch.
/// An error is the reason for leaving the track out.
pub fn fit_track(
    model: &CategoryModel,
    views: &[ObservedView],
    up: Option<Vector3<f64>>,
    support: Option<&Plane>,
    grid: &So3Grid,
    settings: &MapSettings,
) -> Result<ObjectFit, TrackFitError> {
    let scene = SceneConstraints {
        support: support.copied(),
        up,
    };
    let started = Instant::now();
    if views.is_empty() {
        return Err(TrackFitError::NoViews);
    }
    let world_points: Vec<Point3<f64>> = views
        .iter()
        .flat_map(|v| v.fit.points.iter().map(|p| v.world_from_camera * p))
        .collect();
    let scale = scale_from_points(
        &world_points,
        model.config.extent_mean_m,
        model.config.extent_std_m,
    );
    let network = match settings.initializer {
        Initializer::GridSearch => None,
        Initializer::Auto => model.init_net.as_ref(),
        Initializer::Network => Some(
            model
                .init_net
                .as_ref()
                .ok_or_else(|| TrackFitError::NoNetwork(model.config.name.clone()))?,
        ),
    };
    let (estimates, latents) = view_estimates(model, views, up, grid, settings, network, scale)?;
    let (seed, seed_latent) = seed_view(&estimates, &latents, settings)?;
    let hypotheses = orientation_hypotheses(
        model,
        views,
        grid,
        settings,
        &estimates,
        seed,
        network.map(|_| &seed_latent),
        &world_points,
        up.as_ref(),
    )?;
    let fit_views: Vec<FitView> = views.iter().map(|v| v.fit.clone()).collect();
    // A start without a predicted latent is the prototype that best explains the views. Chosen that way
    // for network tracks too, a prototype replaced the network's latent worse than it (development set:
    // bottles 5° 1 cm 0.88 -> 0.75, mugs 0.83 -> 0.50, laptops 0.75 -> 0.62); they join the halving below.
    let chosen = if settings.prototypes && !settings.mean_shape && network.is_none() {
        best_prototype(
            model,
            &seed_latent,
            &hypotheses,
            &world_points,
            &fit_views,
            &scene,
            settings,
        )?
    } else {
        None
    };
    let (start_prototype, mut hypotheses) = match chosen {
        Some((k, aligned)) => (Some(k), starts(&aligned, model.prototypes[k])),
        None => (None, starts(&hypotheses, seed_latent)),
    };
    // A network track keeps its predicted latent as the first start, and its prototypes, aligned
    // at the first hypothesis, join the successive halving as starts of their own, judged by the halving's
    // residual (depth, SDF, free space). Only on a known support: the starts are told apart by what the
    // camera saw around the object (free space and the support); without one (the multi-view protocol's
    // object in empty space) they lost (mug, 3 views: CD 1.576 -> 1.701 mm; §5.8). The reference
    // schedule has no halving and keeps the method's starts.
    if settings.prototype_halving
        && matches!(settings.schedule, FitSchedule::CoarseToFine(_))
        && scene.support.is_some()
        && settings.prototypes
        && !settings.mean_shape
        && network.is_some()
    {
        let extra = prototype_starts(
            model,
            &hypotheses,
            &world_points,
            &fit_views,
            &scene,
            settings,
        )?;
        hypotheses.extend(extra);
    }
    let n_hypotheses = hypotheses.len();
    let init_s = started.elapsed().as_secs_f64();
    let fit_started = Instant::now();
    let JointFit {
        state,
        sdf,
        losses,
        kept,
        residuals: all,
    } = match &settings.schedule {
        FitSchedule::Reference => {
            // The method's schedule, with the exact decoder at every iteration as well.
            let exact = MapSettings {
                fit: crate::fit::optimize::FitSettings {
                    relinearize_every: 0,
                    ..settings.fit
                },
                ..settings.clone()
            };
            let start = best_hypothesis(model, &fit_views, &scene, &hypotheses, &exact)?;
            joint_fit(model, &fit_views, &scene, &start, &exact)?
        }
        FitSchedule::CoarseToFine(schedule) => coarse_to_fine(
            model,
            &fit_views,
            &scene,
            &hypotheses,
            settings,
            // Only the grid search measures the scale from the points; the network predicts it.
            &CoarseToFine {
                hold_measured_scale: schedule.hold_measured_scale && network.is_none(),
                ..*schedule
            },
        )?,
    };
    let records: Vec<ViewResidualRecord> = all
        .iter()
        .zip(views)
        .zip(&kept)
        .map(|((r, v), k)| ViewResidualRecord {
            frame: v.frame,
            depth_loss_m: r.depth_loss,
            sdf_loss_m: r.sdf_loss,
            inlier_fraction: r.inlier_fraction,
            free_space_fraction: r.free_space_fraction,
            dropped: !k,
        })
        .collect();
    let used: Vec<&ViewResidualRecord> = records.iter().filter(|r| !r.dropped).collect();
    let n = used.len().max(1) as f64;
    let score = used
        .iter()
        .map(|r| r.inlier_fraction.unwrap_or(0.0))
        .sum::<f64>()
        / n;
    // Without iterations (init only) the loss is that of the initial state.
    let final_loss = losses.last().copied().unwrap_or_else(|| {
        all.iter()
            .map(|r| {
                settings.fit.depth_weight * r.depth_loss + settings.fit.sdf_weight * r.sdf_loss
            })
            .sum()
    });
    if !final_loss.is_finite() || !score.is_finite() {
        return Err(TrackFitError::Diverged);
    }
    let mesh = crate::mesh::extract_surface(&sdf, MESH_ISO_LEVEL, state.world_from_object.scale)?;
    if mesh.triangles.is_empty() {
        return Err(TrackFitError::EmptyMesh);
    }
    let normalized = normalized_residual(
        used.iter()
            .map(|r| (r.inlier_fraction, r.free_space_fraction, r.sdf_loss_m)),
    );
    Ok(ObjectFit {
        state,
        sdf,
        mesh,
        residuals: records,
        normalized_residual: normalized,
        score,
        final_loss,
        init: InitRecord {
            method: if network.is_some() {
                "network"
            } else {
                "grid_search"
            }
            .into(),
            seed_frame: views[seed.0].frame,
            peak_probability: seed.1.peak,
            hypotheses: n_hypotheses,
            start_prototype,
        },
        timings: ObjectTimings {
            init_s,
            fit_s: fit_started.elapsed().as_secs_f64(),
        },
    })
}

/// Per-view grid probabilities, moved to the world with each view's pose, and each view's latent (the
/// network's, or 0 for the grid search). Views without points are left out.
fn view_estimates(
    model: &CategoryModel,
    views: &[ObservedView],
    up: Option<Vector3<f64>>,
    grid: &So3Grid,
    settings: &MapSettings,
    network: Option<&crate::init::model::InitModel>,
    scale: f64,
) -> Result<(Vec<IndexedEstimate>, Vec<[f32; LATENT_SIZE]>), TrackFitError> {
    let mut estimates: Vec<IndexedEstimate> = Vec::new();
    let mut latents: Vec<[f32; LATENT_SIZE]> = Vec::new();
    for (i, v) in views.iter().enumerate() {
        if v.fit.points.is_empty() {
            continue;
        }
        let up_camera = up.map(|u| v.fit.camera_from_world.rotation * u);
        if let Some(net) = network {
            // The network's cells are rotations in the OpenGL camera frame: so is the prior's up vector.
            let prior = match up_camera {
                Some(u) => Some(upright_prior(grid, &flip_vector(&u), UPRIGHT_KAPPA)?),
                None => None,
            };
            let range = network_scale_range(model.config.extent_mean_m, model.config.extent_std_m);
            match network_view_estimate(net, &v.fit.points, grid, prior.as_deref(), range, scale) {
                Ok(est) => {
                    latents.push(est.latent);
                    estimates.push((i, est.estimate));
                    continue;
                }
                // `auto` falls back to the grid search for this view; `network` makes it a reason.
                Err(e) if settings.initializer == Initializer::Network => return Err(e.into()),
                Err(_) => {}
            }
        }
        let prior = match up_camera {
            Some(u) => Some(upright_prior(grid, &u, UPRIGHT_KAPPA)?),
            None => None,
        };
        let est = initialize_view(
            &v.fit.points,
            &model.mean_shape,
            scale,
            grid,
            prior.as_deref(),
        )?;
        latents.push([0.0; LATENT_SIZE]);
        estimates.push((i, est));
    }
    Ok((estimates, latents))
}

/// The view that seeds the track (method §5.2 "best": the highest grid peak, strictly greater, starting
/// from 0; or the first) and its latent (0 with `mean_shape`).
fn seed_view<'a>(
    estimates: &'a [IndexedEstimate],
    latents: &[[f32; LATENT_SIZE]],
    settings: &MapSettings,
) -> Result<(&'a IndexedEstimate, [f32; LATENT_SIZE]), TrackFitError> {
    let seed = match settings.init_view {
        InitView::First => estimates.first(),
        InitView::Best => estimates
            .iter()
            .fold(None, |b: Option<&IndexedEstimate>, e| match b {
                Some(b) if b.1.peak >= e.1.peak => Some(b),
                _ => Some(e),
            }),
    }
    .ok_or(TrackFitError::NoPoints)?;
    let latent = estimates
        .iter()
        .position(|e| std::ptr::eq(e, seed))
        .filter(|_| !settings.mean_shape)
        .map_or([0.0; LATENT_SIZE], |k| latents[k]);
    Ok((seed, latent))
}

/// Orientation hypotheses in the world, best first: the seed view's best distinct cells and (with more
/// than one hypothesis) every other view's best cell, ranked by the SDF of all views' points against the
/// seed's shape (`network_latent` decoded, else the mean shape), the best `settings.hypotheses` kept and
/// each also turned about its up axis (or flipped, for rotationally symmetric categories, unless the
/// upright prior gave the up axis its sign). Under the upright prior (`up`, world frame) a hypothesis
/// tilted more than [`MAX_UPRIGHT_TILT_RAD`] is stood up first (see [`stood_up`]).
#[allow(clippy::too_many_arguments)] // the steps of one fit, each named where it is passed
fn orientation_hypotheses(
    model: &CategoryModel,
    views: &[ObservedView],
    grid: &So3Grid,
    settings: &MapSettings,
    estimates: &[IndexedEstimate],
    seed: &IndexedEstimate,
    network_latent: Option<&[f32; LATENT_SIZE]>,
    world_points: &[Point3<f64>],
    up: Option<&Vector3<f64>>,
) -> Result<Vec<Similarity>, TrackFitError> {
    let signed_up = up.is_some();
    let to_world = |view: usize, est: &ViewEstimate, cell: usize| -> Similarity {
        let camera_from_object = Similarity::new(
            Isometry3::from_parts(
                Translation3::from(est.positions[cell].coords),
                est.cell_rotation(grid, cell),
            ),
            est.camera_from_object.scale,
        );
        camera_from_object.premultiply(&views[view].world_from_camera)
    };
    let mut hypotheses: Vec<Similarity> = top_cells(&seed.1, grid, settings.seed_cells)
        .into_iter()
        .map(|c| to_world(seed.0, &seed.1, c))
        .collect();
    if settings.hypotheses > 1 {
        hypotheses.extend(
            estimates
                .iter()
                .filter(|(i, _)| *i != seed.0)
                .map(|(i, e)| to_world(*i, e, e.best_cell)),
        );
    }
    // The prior multiplies the grid's probabilities, but a view's data can outweigh it: a short wide tin
    // matches a standard can lying on its side better than one standing. An object under the prior
    // stands, so a tilted hypothesis is stood up (its heading kept) before the ranking.
    if let Some(up) = up {
        for h in &mut hypotheses {
            *h = stood_up(h, up);
        }
    }
    // Hypotheses are ranked against the seed's shape: the network's latent, or the mean shape.
    let seed_shape = match network_latent {
        Some(latent) => model.decoder.forward(latent)?,
        None => model.mean_shape.clone(),
    };
    let mut scored: Vec<(f64, Similarity)> = hypotheses
        .into_iter()
        .map(|h| (multi_view_sdf_score(&seed_shape, world_points, &h), h))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.truncate(settings.hypotheses.max(1));
    // The heading about the object's up axis is what one view of the mean shape gets wrong most (a mug
    // seen with its handle hidden): every hypothesis is also tried turned by multiples of 360°/headings
    // about its own y axis. A rotationally symmetric object has no heading, but a view can leave it upside
    // down (a can's top and bottom differ by a few millimetres of taper): it is tried flipped instead, by a
    // half-turn about its x axis.
    let turns: Vec<nalgebra::UnitQuaternion<f64>> = match model.config.symmetry {
        _ if settings.headings <= 1 => vec![nalgebra::UnitQuaternion::identity()],
        // On a support the prior knows which way is up: a flipped can would stand on its lid.
        crate::shape::registry::Symmetry::Y if signed_up => {
            vec![nalgebra::UnitQuaternion::identity()]
        }
        crate::shape::registry::Symmetry::Y => vec![
            nalgebra::UnitQuaternion::identity(),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        ],
        crate::shape::registry::Symmetry::None => (0..settings.headings)
            .map(|k| {
                nalgebra::UnitQuaternion::from_axis_angle(
                    &Vector3::y_axis(),
                    k as f64 * std::f64::consts::TAU / settings.headings as f64,
                )
            })
            .collect(),
    };
    Ok(scored
        .into_iter()
        .flat_map(|(_, h)| {
            turns.iter().map(move |turn| {
                let mut turned = h;
                turned.isometry.rotation = h.isometry.rotation * turn;
                turned
            })
        })
        .collect())
}

/// Hypotheses under the upright prior whose object +y is tilted more than this from the support's
/// normal are stood up before the fit, radians (30°: objects on a table stand within a few degrees, and
/// the grid cells are about 15° apart).
pub const MAX_UPRIGHT_TILT_RAD: f64 = std::f64::consts::PI / 6.0;

/// `h` with its object +y turned onto `up` (world frame, unit) by the smallest rotation, when it is
/// tilted more than [`MAX_UPRIGHT_TILT_RAD`] from it; position and scale kept.
pub fn stood_up(h: &Similarity, up: &Vector3<f64>) -> Similarity {
    let y = h.isometry.rotation * Vector3::y();
    if y.angle(up) <= MAX_UPRIGHT_TILT_RAD {
        return *h;
    }
    // Upside down exactly: a half-turn about the object's own x axis.
    let turn = nalgebra::UnitQuaternion::rotation_between(&y, up).unwrap_or_else(|| {
        nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(h.isometry.rotation * Vector3::x()),
            std::f64::consts::PI,
        )
    });
    let mut upright = *h;
    upright.isometry.rotation = turn * h.isometry.rotation;
    upright
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn pose(rotation: UnitQuaternion<f64>) -> Similarity {
        Similarity::new(
            Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.05), rotation),
            0.07,
        )
    }

    #[test]
    fn tilted_hypotheses_are_stood_up_with_their_heading() {
        let up = Vector3::z();
        // Canonical y up along the world z, heading 40° about z.
        let standing = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let heading = |s: &Similarity| s.isometry.rotation * Vector3::x();
        // Lying on its side: 80° about its own x axis.
        let lying = pose(standing * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.4));
        let stood = stood_up(&lying, &up);
        assert!((stood.isometry.rotation * Vector3::y() - up).norm() < 1e-9);
        assert!(
            (heading(&stood) - heading(&lying)).norm() < 1e-9,
            "heading kept"
        );
        assert_eq!(stood.isometry.translation, lying.isometry.translation);
        assert_eq!(stood.scale, lying.scale);
        // Upside down: stood up as well.
        let flipped = pose(
            standing * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let stood = stood_up(&flipped, &up);
        assert!((stood.isometry.rotation * Vector3::y() - up).norm() < 1e-6);
        // A small tilt is the data's, not a wrong hypothesis: unchanged.
        let tilted = pose(standing * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.2));
        assert_eq!(stood_up(&tilted, &up), tilted);
    }

    fn shipped_can() -> CategoryModel {
        let registry = crate::shape::registry::ModelRegistry::new(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models"),
        );
        CategoryModel::load(&registry, "can").unwrap()
    }

    /// Points on `shape`'s zero level set (its marching-cubes vertices) placed in the world at `h`.
    fn surface_points(shape: &SdfGrid, h: &Similarity) -> Vec<Point3<f64>> {
        crate::mesh::extract_surface(shape, 0.0, 1.0)
            .unwrap()
            .vertices
            .iter()
            .map(|v| h.transform_point(v))
            .collect()
    }

    #[test]
    fn the_prototype_whose_surface_the_points_lie_on_is_chosen() {
        let model = shipped_can();
        assert!(model.prototypes.len() >= 4, "the can ships prototypes");
        let h = pose(UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3));
        let zero = [0.0; LATENT_SIZE];
        let choose = |points: &[Point3<f64>]| {
            best_prototype(
                &model,
                &zero,
                &[h],
                points,
                &[],
                &SceneConstraints::default(),
                &MapSettings::default(),
            )
            .unwrap()
            .map(|c| c.0)
        };
        for k in [1, model.prototypes.len() - 1] {
            let points = surface_points(&model.prototype_shapes().unwrap()[k], &h);
            assert_eq!(choose(&points), Some(k));
        }
        // Points of the mean shape itself: no prototype beats the seed's latent.
        assert_eq!(choose(&surface_points(&model.mean_shape, &h)), None);
    }

    #[test]
    fn prototypes_of_other_weights_are_refused_by_name() {
        let tmp = tempfile::tempdir().unwrap();
        let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/can");
        let dir = tmp.path().join("can");
        std::fs::create_dir_all(dir.join("vae_broadened")).unwrap();
        std::fs::copy(src.join("category.toml"), dir.join("category.toml")).unwrap();
        for f in ["vae.safetensors", "prototypes.json"] {
            std::fs::copy(
                src.join("vae_broadened").join(f),
                dir.join("vae_broadened").join(f),
            )
            .unwrap();
        }
        let registry = crate::shape::registry::ModelRegistry::new(tmp.path());
        assert!(CategoryModel::load(&registry, "can").is_ok());
        let path = dir.join("vae_broadened/prototypes.json");
        let mut file = crate::shape::LatentPrototypes::read(&path).unwrap();
        file.vae_fnv1a64 = crate::shape::prototypes::fnv1a64_hex(b"other weights");
        file.write(&path).unwrap();
        let e = CategoryModel::load(&registry, "can")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("prototypes.json") && e.contains("belongs to other VAE weights"),
            "{e}"
        );
    }
}
