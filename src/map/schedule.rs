//! How a track's fit spends its iterations. The reference schedule fits every orientation hypothesis for
//! the same number of iterations at full resolution and then runs the joint fit at full resolution. The
//! coarse-to-fine schedule (the default) spends pixels where they inform: hypotheses compete on coarse
//! views by successive halving, the winner's optimizer (variables and Adam moments) carries on into the
//! joint fit, which climbs from coarse views to full resolution for its last iterations (there with the
//! exact decoder; before, with the decoder linearized every `relinearize_every` iterations). Both end by
//! dropping the views the fit does not explain and refining on the rest, and both compare hypotheses by the
//! normalized residual defined here.

use std::borrow::Cow;

use rayon::prelude::*;

use super::MapSettings;
use super::fit_error::TrackFitError;
use super::models::CategoryModel;
use crate::fit::optimize::{
    FitResult, FitSettings, FitState, FitView, Optimizer, SceneConstraints, fit_object_on,
    residuals,
};
use crate::fit::pyramid::subsample_view;
use crate::shape::SdfGrid;

/// Distance that makes one unit of the normalized residual, metres (mean |SDF| of the observed points).
pub const RESIDUAL_DISTANCE_M: f64 = 0.01;
/// Observed pixels a view keeps at the coarse level (at least, unless it has fewer): enough for the
/// silhouette and the depth of an object's visible side, a few hundred rays per view.
pub const COARSE_PIXELS: usize = 400;
/// Observed pixels a view keeps at the middle level.
pub const MIDDLE_PIXELS: usize = 1600;
/// Observed pixels a view keeps at the full-resolution level: a view with at least 4× this many (an
/// object close to the camera) is subsampled there too, so that the cost of the last iterations follows
/// the object's shape, not its size in the image.
pub const FULL_PIXELS: usize = 3200;
/// The largest pixel stride of a coarse view.
pub const MAX_STRIDE: usize = 8;
/// Index of the full-resolution level among the joint fit's three: it runs with the exact decoder.
const FULL_LEVEL: usize = 2;

/// The coarse-to-fine schedule's settings. Its iteration counts derive from those of [`MapSettings`]:
/// the joint fit runs `fit.iterations` times each level's share (the shares may add up to more than 1:
/// coarse iterations cost little), and the refinement `refine_iterations`, half at the middle level and
/// half at full resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoarseToFine {
    /// Observed pixels per view at the coarse level: each view gets the largest pixel stride (at most
    /// [`MAX_STRIDE`]) that keeps at least this many.
    pub coarse_pixels: usize,
    /// Observed pixels per view at the middle level.
    pub middle_pixels: usize,
    /// Observed pixels per view at the full-resolution level (and in the refinement's second half);
    /// `None`: every pixel.
    pub full_pixels: Option<usize>,
    /// Iterations per round of successive halving (coarse level): after each round the worse half of the
    /// hypotheses by normalized residual is dropped, until one is left. 0: the first hypothesis only.
    pub halving_iterations: usize,
    /// Iterations of the joint fit on coarse, middle and full-resolution views, as multiples of
    /// `fit.iterations`.
    pub shares: [f64; 3],
    /// With more than two hypotheses, the first halving round fits their poses against the starting
    /// shape only (one decode per hypothesis instead of one per iteration).
    pub pose_only_first_round: bool,
    /// A track whose scale was measured from its observed points (the grid-search initializer, which
    /// starts from the mean shape; the mapper clears this for tracks the network initialized) holds that
    /// scale through the halving rounds and the coarse level, so that the latent adapts before the scale
    /// does: from the mean shape a slim can would otherwise shrink before it slims.
    pub hold_measured_scale: bool,
    /// On a support, a halving round also scores how far each start's lowest point lies from the plane
    /// ([`halving_score`]): of two starts that explain the views alike, the one standing on the table wins
    /// (a shape whose proportions fit the object; measured: a thermos whose start floated 1.7 cm).
    pub score_support_gap: bool,
    /// On a support, when most views look down on the object's observed top, a halving round also
    /// scores how far each start's top lies from it ([`halving_score`]; measured: the development
    /// sets' heights within 1 cm 0.92 → 0.96 and 0.88 → 0.91).
    pub score_top: bool,
}

impl Default for CoarseToFine {
    fn default() -> Self {
        Self {
            coarse_pixels: COARSE_PIXELS,
            middle_pixels: MIDDLE_PIXELS,
            full_pixels: Some(FULL_PIXELS),
            halving_iterations: 10,
            shares: [0.6, 0.5, 0.5],
            pose_only_first_round: true,
            hold_measured_scale: true,
            score_support_gap: true,
            score_top: true,
        }
    }
}

impl CoarseToFine {
    /// The joint fit's coarse, middle and full-resolution iterations for `iterations` (`fit.iterations`).
    pub fn split(&self, iterations: usize) -> [usize; 3] {
        self.shares
            .map(|share| (iterations as f64 * share.max(0.0)).round() as usize)
    }
}

/// How a track's fit spends its iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FitSchedule {
    /// Every hypothesis `hypothesis_iterations` at full resolution, the best one's joint fit
    /// `fit.iterations` at full resolution, then `refine_iterations`, with the exact decoder at every
    /// iteration (the schedule before coarse-to-fine and the linearized decoder, kept for comparison:
    /// `--schedule reference`).
    Reference,
    /// Successive halving on coarse views, then coarse → middle → full (the default).
    CoarseToFine(CoarseToFine),
}

impl Default for FitSchedule {
    fn default() -> Self {
        Self::CoarseToFine(CoarseToFine::default())
    }
}

/// The pixel stride that keeps at least `target` of a view's `pixels` observed pixels (1 when it has
/// fewer), at most [`MAX_STRIDE`].
pub fn stride_for(pixels: usize, target: usize) -> usize {
    let ratio = pixels as f64 / target.max(1) as f64;
    (ratio.sqrt().floor() as usize).clamp(1, MAX_STRIDE)
}

/// Each view at the stride that keeps `target` of its observed pixels; the views themselves (borrowed,
/// not copied) when none is large enough to subsample.
pub(super) fn level(views: &[FitView], target: usize) -> Cow<'_, [FitView]> {
    if views
        .iter()
        .all(|v| stride_for(v.points.len(), target) <= 1)
    {
        return Cow::Borrowed(views);
    }
    Cow::Owned(
        views
            .iter()
            .map(|v| subsample_view(v, stride_for(v.points.len(), target)))
            .collect(),
    )
}

/// The fit of one track by the coarse-to-fine schedule: `hypotheses` (world poses with their starting
/// latents, best first) compete by successive halving on coarse views, the winner's optimizer runs the
/// joint fit from coarse to full resolution, then the views it does not explain are dropped and the rest
/// refined. The caller clears [`CoarseToFine::hold_measured_scale`] for hypotheses whose scale was not
/// measured from the points.
pub(super) fn coarse_to_fine(
    model: &CategoryModel,
    fit_views: &[FitView],
    scene: &SceneConstraints,
    hypotheses: &[FitState],
    settings: &MapSettings,
    schedule: &CoarseToFine,
) -> Result<JointFit, TrackFitError> {
    let coarse = level(fit_views, schedule.coarse_pixels);
    let middle = level(fit_views, schedule.middle_pixels);
    let full = full_level(fit_views, schedule.full_pixels);
    let start = |initial: &FitState| -> Result<Optimizer<'_>, TrackFitError> {
        Ok(
            Optimizer::new(&model.decoder, &coarse, initial, &settings.fit)
                .map_err(TrackFitError::Joint)?
                .with_constraints(scene),
        )
    };
    let mut alive = hypotheses
        .iter()
        .map(start)
        .collect::<Result<Vec<_>, _>>()?;
    for optimizer in &mut alive {
        optimizer.hold_scale(schedule.hold_measured_scale);
    }
    let pose_only = schedule.pose_only_first_round
        && settings.fit.shape_optimization
        && alive.len() > 2
        && schedule.halving_iterations > 0;
    if pose_only {
        for optimizer in &mut alive {
            optimizer
                .set_shape_optimization(false)
                .map_err(TrackFitError::Joint)?;
        }
    }
    let observed_top = scene
        .support
        .as_ref()
        .filter(|_| schedule.score_top)
        .and_then(|plane| observed_top(fit_views, plane));
    let mut round = 0;
    while alive.len() > 1 && schedule.halving_iterations > 0 {
        if pose_only && round == 1 {
            for optimizer in &mut alive {
                optimizer
                    .set_shape_optimization(true)
                    .map_err(TrackFitError::Joint)?;
            }
        }
        round += 1;
        // A hypothesis that diverges is just a bad hypothesis.
        let mut scored: Vec<(f64, Optimizer<'_>)> = alive
            .into_par_iter()
            .filter_map(|mut optimizer| {
                for _ in 0..schedule.halving_iterations {
                    optimizer.step().ok()?;
                }
                let (residuals, extent) = optimizer
                    .residuals_and_support(schedule.score_support_gap || observed_top.is_some())
                    .ok()?;
                let gap = extent.gap_m.filter(|_| schedule.score_support_gap);
                let top_error = observed_top.zip(extent.top_m).map(|(seen, top)| top - seen);
                let loss = halving_score(&residuals, gap, top_error);
                loss.is_finite().then_some((loss, optimizer))
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        let keep = scored.len().div_ceil(2);
        alive = scored.into_iter().take(keep).map(|(_, o)| o).collect();
    }
    let mut optimizer = alive
        .into_iter()
        .next()
        .ok_or(TrackFitError::HypothesesDiverged)?;
    if pose_only && round == 1 {
        // Two hypotheses or fewer after one round: the winner gets its shape back.
        optimizer
            .set_shape_optimization(true)
            .map_err(TrackFitError::Joint)?;
    }
    let mut losses = Vec::new();
    let levels: [&[FitView]; 3] = [&coarse, &middle, &full];
    for (level, (views, iterations)) in levels
        .into_iter()
        .zip(schedule.split(settings.fit.iterations))
        .enumerate()
    {
        optimizer.set_views(views).map_err(TrackFitError::Joint)?;
        if level > 0 {
            optimizer.hold_scale(false);
        }
        if level == FULL_LEVEL {
            // The last iterations decide the result: the exact decoder there.
            optimizer.set_relinearize_every(0);
        }
        for _ in 0..iterations {
            losses.push(optimizer.step().map_err(TrackFitError::Joint)?);
        }
    }
    let result = FitResult {
        state: optimizer.state(),
        residuals: optimizer.residuals().map_err(TrackFitError::Joint)?,
        losses,
    };
    drop_and_refine(model, fit_views, scene, result, Some(schedule), settings)
}

/// The views of the full-resolution level: [`level`] at `pixels`, or every view as it is.
fn full_level(views: &[FitView], pixels: Option<usize>) -> Cow<'_, [FitView]> {
    pixels.map_or(Cow::Borrowed(views), |p| level(views, p))
}

/// The start of the joint fit among `hypotheses` (poses with their starting latents): the only
/// hypothesis, or the one whose short fit ends with the lowest normalized residual.
pub(super) fn best_hypothesis(
    model: &CategoryModel,
    fit_views: &[FitView],
    scene: &SceneConstraints,
    hypotheses: &[FitState],
    settings: &MapSettings,
) -> Result<FitState, TrackFitError> {
    let first = hypotheses.first().ok_or(TrackFitError::NoPoints)?;
    if hypotheses.len() == 1 || settings.hypothesis_iterations == 0 {
        return Ok(*first);
    }
    // Shape and pose, as in the final fit: measured on synthetic mug scenes, 15 pose-only iterations
    // picked the wrong heading for 3 of 4 mugs, 30 iterations with the shape free for 1 of 4 (whose
    // handle may be hidden in every view).
    let short = FitSettings {
        iterations: settings.hypothesis_iterations,
        ..settings.fit
    };
    let mut best: Option<(f64, FitState)> = None;
    for h in hypotheses {
        // A hypothesis that diverges is just a bad hypothesis.
        if let Ok(r) = fit_object_on(&model.decoder, fit_views, scene, h, &short) {
            let loss = residual_of_views(&r.residuals);
            if loss.is_finite() && best.as_ref().is_none_or(|b| loss < b.0) {
                best = Some((loss, r.state));
            }
        }
    }
    Ok(best.ok_or(TrackFitError::HypothesesDiverged)?.1)
}

/// What the joint fit of one track ends with.
pub(super) struct JointFit {
    /// Final state.
    pub(super) state: FitState,
    /// Its decoded SDF.
    pub(super) sdf: SdfGrid,
    /// Loss per iteration (of the refinement, when there was one).
    pub(super) losses: Vec<f64>,
    /// Which views were kept.
    pub(super) kept: Vec<bool>,
    /// Every view's residuals at the final state.
    pub(super) residuals: Vec<crate::fit::optimize::ViewResidual>,
}

/// The joint fit over all views from `start`; views that it does not explain (wrong association,
/// occlusion: inlier fraction below the setting) are then dropped and the rest refined.
pub(super) fn joint_fit(
    model: &CategoryModel,
    fit_views: &[FitView],
    scene: &SceneConstraints,
    start: &FitState,
    settings: &MapSettings,
) -> Result<JointFit, TrackFitError> {
    let result = fit_object_on(&model.decoder, fit_views, scene, start, &settings.fit)
        .map_err(TrackFitError::Joint)?;
    drop_and_refine(model, fit_views, scene, result, None, settings)
}

/// After a joint fit over all of `fit_views` (`result`, its residuals over the same views): the views it
/// does not explain are dropped and the rest refined for `settings.refine_iterations` from its state, at
/// full resolution, or with the coarse-to-fine `schedule` the first half on views subsampled to its
/// middle level's pixels and the second at its full level's ([`CoarseToFine::full_pixels`]).
pub(super) fn drop_and_refine(
    model: &CategoryModel,
    fit_views: &[FitView],
    scene: &SceneConstraints,
    mut result: crate::fit::optimize::FitResult,
    schedule: Option<&CoarseToFine>,
    settings: &MapSettings,
) -> Result<JointFit, TrackFitError> {
    let refine_iterations = settings.refine_iterations;
    let mut kept: Vec<bool> = result
        .residuals
        .iter()
        .map(|r| r.inlier_fraction.unwrap_or(0.0) >= settings.min_inlier_fraction)
        .collect();
    if !kept.iter().any(|k| *k) {
        kept = vec![true; fit_views.len()];
    }
    if !(kept.iter().any(|k| !k) && refine_iterations > 0) {
        // The fit already rendered every view at its final state.
        return Ok(JointFit {
            sdf: result.state.shape(&model.decoder)?,
            residuals: std::mem::take(&mut result.residuals),
            state: result.state,
            losses: result.losses,
            kept,
        });
    }
    let kept_views: Vec<FitView> = fit_views
        .iter()
        .zip(&kept)
        .filter(|(_, k)| **k)
        .map(|(v, _)| v.clone())
        .collect();
    let refined = match schedule {
        None => {
            let refine = FitSettings {
                iterations: refine_iterations,
                ..settings.fit
            };
            fit_object_on(&model.decoder, &kept_views, scene, &result.state, &refine)
                .map_err(TrackFitError::Refinement)?
        }
        Some(schedule) => {
            let middle = level(&kept_views, schedule.middle_pixels);
            let full = full_level(&kept_views, schedule.full_pixels);
            let mut optimizer =
                Optimizer::new(&model.decoder, &middle, &result.state, &settings.fit)
                    .map_err(TrackFitError::Refinement)?
                    .with_constraints(scene);
            let mut losses = Vec::with_capacity(refine_iterations);
            for k in 0..refine_iterations {
                if k == refine_iterations / 2 {
                    optimizer
                        .set_views(&full)
                        .map_err(TrackFitError::Refinement)?;
                    optimizer.set_relinearize_every(0);
                }
                losses.push(optimizer.step().map_err(TrackFitError::Refinement)?);
            }
            crate::fit::optimize::FitResult {
                state: optimizer.state(),
                losses,
                residuals: Vec::new(),
            }
        }
    };
    let sdf = refined.state.shape(&model.decoder)?;
    let all = residuals(
        &sdf,
        fit_views,
        &refined.state.world_from_object,
        settings.fit.threshold,
        settings.fit.free_space_term(),
    )
    .map_err(TrackFitError::Residuals)?;
    Ok(JointFit {
        state: refined.state,
        sdf,
        losses: refined.losses,
        kept,
        residuals: all,
    })
}

/// A halving round's score of one start: [`residual_of_views`], plus, with the `gap` (metres) from its
/// lowest point to the support plane, `|gap|` / [`RESIDUAL_DISTANCE_M`] counted like one more view's SDF
/// term (divided by the number of views, as the views' terms are), and the same of `top_error`, the
/// height of its top above the observed top (metres).
pub(super) fn halving_score(
    residuals: &[crate::fit::optimize::ViewResidual],
    gap: Option<f64>,
    top_error: Option<f64>,
) -> f64 {
    let per_view = |e: Option<f64>| {
        e.map_or(0.0, |e| {
            e.abs() / RESIDUAL_DISTANCE_M / residuals.len().max(1) as f64
        })
    };
    residual_of_views(residuals) + per_view(gap) + per_view(top_error)
}

/// Percentile of the observed points' heights taken as the observed top (noise: the top 0.5 % are left).
const OBSERVED_TOP_PERCENTILE: f64 = 0.995;
/// Cameras at least this far above the observed top look down on it, metres.
const CAMERA_ABOVE_TOP_M: f64 = 0.05;

/// The [`OBSERVED_TOP_PERCENTILE`] of the views' observed points' heights above `plane`, metres, when most
/// views' cameras look down on it from [`CAMERA_ABOVE_TOP_M`] above (so that the top is seen, not only
/// the sides).
fn observed_top(views: &[FitView], plane: &crate::segment::Plane) -> Option<f64> {
    let top = super::height_percentile(views.iter(), plane, OBSERVED_TOP_PERCENTILE)?;
    let above = views
        .iter()
        .filter(|v| {
            let c = v.camera_from_world.inverse() * nalgebra::Point3::origin();
            plane.distance(&c) > top + CAMERA_ABOVE_TOP_M
        })
        .count();
    (2 * above > views.len()).then_some(top)
}

/// [`normalized_residual`] of a fit's residuals over its views.
pub(super) fn residual_of_views(residuals: &[crate::fit::optimize::ViewResidual]) -> f64 {
    normalized_residual(
        residuals
            .iter()
            .map(|v| (v.inlier_fraction, v.free_space_fraction, v.sdf_loss)),
    )
}

/// Mean over views of (1 − inlier fraction) + free-space fraction, plus mean |SDF| /
/// [`RESIDUAL_DISTANCE_M`], over views given as (inlier fraction, free-space fraction, SDF loss in metres);
/// a view without observed pixels counts as no inliers. Surface rendered where the camera saw through
/// counts like an observed pixel left unexplained.
pub fn normalized_residual(views: impl Iterator<Item = (Option<f64>, f64, f64)>) -> f64 {
    let (mut n, mut outliers, mut sdf) = (0usize, 0.0, 0.0);
    for (inliers, free_space, sdf_loss) in views {
        n += 1;
        outliers += 1.0 - inliers.unwrap_or(0.0) + free_space;
        sdf += sdf_loss;
    }
    if n == 0 {
        return f64::INFINITY;
    }
    (outliers + sdf / RESIDUAL_DISTANCE_M) / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_start_off_the_table_scores_worse() {
        let view = crate::fit::optimize::ViewResidual {
            depth_loss: 0.002,
            overlap: 100,
            sdf_loss: 0.002,
            inlier_fraction: Some(0.9),
            free_space_fraction: 0.05,
        };
        let views = [view, view];
        let base = residual_of_views(&views);
        assert_eq!(halving_score(&views, None, None), base);
        // 1.7 cm above or below the plane, or a top 1.7 cm off: 1.7 / 2 views more.
        for e in [0.017, -0.017] {
            assert!((halving_score(&views, Some(e), None) - base - 0.85).abs() < 1e-9);
            assert!((halving_score(&views, None, Some(e)) - base - 0.85).abs() < 1e-9);
        }
    }

    #[test]
    fn iterations_split_over_the_levels() {
        let schedule = CoarseToFine {
            shares: [0.6, 0.5, 0.3],
            ..CoarseToFine::default()
        };
        assert_eq!(schedule.split(50), [30, 25, 15]);
        assert_eq!(schedule.split(0), [0, 0, 0]);
        assert_eq!(schedule.split(30), [18, 15, 9]);
        let full_only = CoarseToFine {
            shares: [0.0, -1.0, 1.0],
            ..schedule
        };
        assert_eq!(full_only.split(7), [0, 0, 7]);
    }

    #[test]
    fn strides_keep_the_target_pixels() {
        assert_eq!(stride_for(100, 400), 1);
        assert_eq!(stride_for(400, 400), 1);
        assert_eq!(stride_for(1600, 400), 2);
        assert_eq!(stride_for(10_000, 400), 5);
        assert_eq!(stride_for(10_000, 1600), 2);
        assert_eq!(stride_for(1_000_000, 400), MAX_STRIDE);
        for pixels in [1usize, 399, 401, 3000, 25_000] {
            let s = stride_for(pixels, 400);
            assert!(
                pixels / (s * s) >= 400.min(pixels) || s == 1,
                "{pixels} px, stride {s}"
            );
        }
    }
}
