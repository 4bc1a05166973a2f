//! Joint optimization of one object's pose, scale and shape over all its views (method §5.2): Adam with
//! per-group learning rates on the world-frame position, the (unnormalized) orientation quaternion, the
//! linear scale and the latent code; per iteration the latent is decoded once, every view is rendered and
//! its depth loss and SDF loss are summed, and one backward pass through the decoder gives the latent
//! gradient. The quaternion is renormalized after every step.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector4};

use super::losses::{FREE_SPACE_MARGIN_M, free_space_loss};
use super::support::{SupportLoss, support_gap, support_loss};
use super::{
    OutsidePoints, accumulate_sdf_loss, accumulate_sdf_loss_with, camera_from_object, depth_loss,
    inlier_count, pose_gradient_to_world,
};
use crate::geometry::{PinholeCamera, Similarity};
use crate::io::DepthImage;
use crate::optim::Adam;
use crate::render::{PoseGradient, PreparedGrid, RenderOptions};
use crate::segment::Plane;
use crate::shape::{FastDecoder, LinearizedDecoder, SdfGrid};

use crate::shape::LATENT_SIZE;

/// One observed view of the object: masked depth (metres, 0 outside the mask and beyond the far field), its
/// camera and pose, and the back-projected points of that depth (camera frame).
#[derive(Debug, Clone)]
pub struct FitView {
    /// Intrinsics.
    pub camera: PinholeCamera,
    /// Pose of the world in this camera (inverse of `world_from_camera`).
    pub camera_from_world: Isometry3<f64>,
    /// Observed masked depth, metres.
    pub depth: DepthImage,
    /// Observed points, camera frame (OpenCV optical), metres.
    pub points: Vec<Point3<f64>>,
    /// The frame's observed depth outside the object's own pixels (metres, 0 = unknown): where it lies
    /// behind the rendered surface the camera saw through that surface. `None`: no free-space term.
    pub free_space: Option<DepthImage>,
}

impl FitView {
    /// A view from masked depth: back-projects its valid pixels.
    pub fn new(
        camera: PinholeCamera,
        world_from_camera: &Isometry3<f64>,
        depth: DepthImage,
    ) -> Self {
        let points = crate::io::backproject_depth(&camera, &depth, |_, _| true);
        Self {
            camera,
            camera_from_world: world_from_camera.inverse(),
            depth,
            points,
            free_space: None,
        }
    }

    /// The same view with the free-space term: `free_space` is the frame's depth outside the object's
    /// pixels (same size as the view's depth, metres, 0 = unknown).
    pub fn with_free_space(mut self, free_space: DepthImage) -> Self {
        self.free_space = Some(free_space);
        self
    }
}

/// What the scene says about an object beyond its views (world frame): the support plane it rests on
/// (normal up), which it may not cross and should touch, and the up direction it stands along (unit).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SceneConstraints {
    /// The plane the object rests on: the support terms.
    pub support: Option<Plane>,
    /// The object stands with its +y along this: the upright term.
    pub up: Option<Vector3<f64>>,
}

/// Default weight of the support penetration hinge: that of the SDF loss, since both measure metres of
/// surface where it should not be.
pub const DEFAULT_SUPPORT_WEIGHT: f64 = 3.0;
/// The contact term's weight as a share of the support weight: a gentle pull onto the plane, which the
/// observed points can overrule (a fit must not drag an object down to a table it does not touch).
pub const CONTACT_SHARE_OF_SUPPORT: f64 = 1.0 / 3.0;

/// Default of [`FitSettings::relinearize_every`].
pub const DEFAULT_RELINEARIZE_EVERY: usize = 10;

/// Default [`FitSettings::lr_aspect`]: about 1 % of height against width per step, as the latent's rate.
pub const DEFAULT_LR_ASPECT: f64 = 1e-2;

/// Default [`FitSettings::aspect_prior_weight`]: a 10 % stretch (`a ≈ 0.1`) costs as much as 1 mm more
/// mean depth residual in one view (chosen on the development set: 0.5 and 0.02 did worse, method §5.9).
pub const DEFAULT_ASPECT_PRIOR_WEIGHT: f64 = 0.1;

/// Settings of the optimization (method §5.2 defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    /// Adam steps.
    pub iterations: usize,
    /// Learning rate of the position (metres).
    pub lr_position: f64,
    /// Learning rate of the orientation quaternion.
    pub lr_orientation: f64,
    /// Learning rate of the scale (metres).
    pub lr_scale: f64,
    /// Learning rate of the latent code.
    pub lr_latent: f64,
    /// Learning rate of the log aspect ([`crate::shape::aspect`]); 0 keeps the aspect at its initial value
    /// (the method: the latent alone shapes the object).
    pub lr_aspect: f64,
    /// Weight of the log aspect's prior `w·a²` (loss units; the views' terms are summed, so more views
    /// outweigh it more).
    pub aspect_prior_weight: f64,
    /// Weight of the depth loss.
    pub depth_weight: f64,
    /// Weight of the SDF loss.
    pub sdf_weight: f64,
    /// What the SDF loss does with observed points outside the SDF cube (default: they pull pose and
    /// scale; the method's, ignored, is ablation `ignore_outside`).
    pub outside_points: OutsidePoints,
    /// Weight of the free-space term (views with a free-space depth only; 0 turns it off).
    pub free_space_weight: f64,
    /// How far behind the rendered surface the observed depth must lie to count as free space, metres.
    pub free_space_margin: f64,
    /// Weight of the support penetration hinge (objects fitted on a support plane only; 0 turns it off).
    pub support_weight: f64,
    /// Weight of the support contact term (the lowest point pulled onto the plane; 0 turns it off).
    pub contact_weight: f64,
    /// Weight of the upright term (objects fitted upright only, [`Optimizer::with_constraints`]; 0 turns it
    /// off).
    pub upright_weight: f64,
    /// The level set (normalized SDF units) that must rest on the support: that of the exported mesh
    /// ([`crate::mesh::MESH_ISO_LEVEL`]), so that the simulator's object touches the table.
    pub support_level: f64,
    /// Relative hit threshold of the renderer.
    pub threshold: f64,
    /// Whether the latent is optimized (else it stays at its initial value).
    pub shape_optimization: bool,
    /// Shape iterations per linearization of the decoder: the decoder is linearized at the latent of
    /// every this many iterations (exact there, [`FastDecoder::linearize`]) and the iterations in between
    /// decode by that first-order expansion. 0 or 1: the exact decoder at every iteration (the method).
    pub relinearize_every: usize,
    /// Renderer options.
    pub render: RenderOptions,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            iterations: 50,
            lr_position: 1e-3,
            lr_orientation: 1e-2,
            lr_scale: 1e-3,
            lr_latent: 1e-2,
            lr_aspect: DEFAULT_LR_ASPECT,
            aspect_prior_weight: DEFAULT_ASPECT_PRIOR_WEIGHT,
            depth_weight: 1.0,
            sdf_weight: 3.0,
            outside_points: OutsidePoints::PullPose,
            free_space_weight: 1.0,
            free_space_margin: FREE_SPACE_MARGIN_M,
            support_weight: DEFAULT_SUPPORT_WEIGHT,
            contact_weight: DEFAULT_SUPPORT_WEIGHT * CONTACT_SHARE_OF_SUPPORT,
            support_level: crate::mesh::MESH_ISO_LEVEL,
            upright_weight: super::upright::DEFAULT_UPRIGHT_WEIGHT,
            threshold: 0.005,
            shape_optimization: true,
            relinearize_every: DEFAULT_RELINEARIZE_EVERY,
            render: RenderOptions::default(),
        }
    }
}

/// The optimized variables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitState {
    /// Pose and scale of the normalized SDF frame in the world (scale = half the SDF cube side, metres).
    pub world_from_object: Similarity,
    /// Latent shape code.
    pub latent: [f32; LATENT_SIZE],
    /// Log ratio of height (normalized +y) to width that the decoded grid is stretched by
    /// ([`crate::shape::aspect`]); 0 is the latent's own shape.
    pub log_aspect: f64,
}

impl FitState {
    /// A state of the latent's own aspect.
    pub fn new(world_from_object: Similarity, latent: [f32; LATENT_SIZE]) -> Self {
        Self {
            world_from_object,
            latent,
            log_aspect: 0.0,
        }
    }

    /// This state's SDF grid: the latent decoded, stretched to the state's aspect.
    pub fn shape(&self, decoder: &FastDecoder) -> Result<SdfGrid, crate::shape::FastDecoderError> {
        let sdf = decoder.forward(&self.latent)?;
        Ok(crate::shape::aspect::stretched(sdf, self.log_aspect))
    }
}

/// The cube's half side (metres) of a geometric-mean scale `geo` at log aspect `a`: the stretch squeezes one
/// pair of axes by `e^|a|`, so the cube grows by `e^(|a|/2)` to keep width `geo·e^(−a/2)` and height
/// `geo·e^(a/2)`.
fn cube_scale(geo: f64, log_aspect: f64) -> f64 {
    geo * (0.5 * log_aspect.abs()).exp()
}

/// `d|a|/da / 2`, 0 at `a = 0` (the mean of the one-sided derivatives, as [`crate::shape::aspect::backward`]
/// gives there).
fn half_sign(a: f64) -> f64 {
    if a > 0.0 {
        0.5
    } else if a < 0.0 {
        -0.5
    } else {
        0.0
    }
}

/// Where an object lies against its support plane at a state, metres above the plane ([`FitSettings::support_level`]'s surface).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SupportExtent {
    /// Gap from the lowest point to the plane (negative: below it; `None` when too far above to look,
    /// [`super::support::support_gap`]).
    pub gap_m: Option<f64>,
    /// Height of the top ([`super::support::top_height`]).
    pub top_m: Option<f64>,
}

/// Residuals of one view at a state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewResidual {
    /// Depth L1 over the overlap, metres (0 without overlap).
    pub depth_loss: f64,
    /// Pixels valid in both the observed and the rendered depth.
    pub overlap: usize,
    /// Mean |SDF| at the observed points, metres.
    pub sdf_loss: f64,
    /// Fraction of observed pixels with |D − D̂|/D < 0.03 (`None` without observed pixels).
    pub inlier_fraction: Option<f64>,
    /// Rendered pixels lying in observed free space (beyond the margin) per observed object pixel; 0
    /// without a free-space depth.
    pub free_space_fraction: f64,
}

/// What the optimization returns.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// Final state (the last iterate, as the reference does).
    pub state: FitState,
    /// Weighted total loss at each iteration (before its step).
    pub losses: Vec<f64>,
    /// Residuals of every view at the final state.
    pub residuals: Vec<ViewResidual>,
}

/// Errors of the optimization.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// No view to fit.
    #[error("no view to fit")]
    NoViews,
    /// The loss or a variable became NaN or infinite.
    #[error("optimization diverged at iteration {iteration} (loss {loss})")]
    Diverged {
        /// Iteration.
        iteration: usize,
        /// The loss then.
        loss: f64,
    },
    /// Rendering failed (invalid pose, e.g. a non-positive scale).
    #[error("iteration {iteration}: {cause}")]
    Render {
        /// Iteration.
        iteration: usize,
        /// Cause.
        cause: crate::render::RenderError,
    },
    /// A loss failed.
    #[error("iteration {iteration}: {cause}")]
    Loss {
        /// Iteration.
        iteration: usize,
        /// Cause.
        cause: super::LossError,
    },
    /// The decoder failed (non-finite latent).
    #[error("iteration {iteration}: {cause}")]
    Decoder {
        /// Iteration.
        iteration: usize,
        /// Cause.
        cause: crate::shape::FastDecoderError,
    },
}

fn similarity(position: &Vector3<f64>, orientation: &Vector4<f64>, scale: f64) -> Similarity {
    let q = UnitQuaternion::new_normalize(Quaternion::from(*orientation));
    Similarity::new(
        Isometry3::from_parts(Translation3::from(*position), q),
        scale,
    )
}

/// Loss and gradients of the current variables over all views.
struct Evaluation {
    loss: f64,
    pose: PoseGradient,
    grad_sdf: Vec<f32>,
}

fn evaluate(
    sdf: &crate::shape::SdfGrid,
    views: &[FitView],
    support: Option<&Plane>,
    world_from_object: &Similarity,
    settings: &FitSettings,
    iteration: usize,
) -> Result<Evaluation, FitError> {
    let mut grad_sdf = vec![0.0f32; sdf.values().len()];
    let mut pose = PoseGradient::default();
    let mut loss = 0.0;
    if let Some(plane) = support {
        let sl = support_loss(
            sdf,
            world_from_object,
            plane,
            settings.support_level,
            (settings.support_weight, settings.contact_weight),
            &mut grad_sdf,
        );
        loss += support_value(&sl, settings);
        pose.add_scaled(&sl.pose, 1.0);
    }
    let prepared = PreparedGrid::new(sdf);
    for view in views {
        let cfo = camera_from_object(&view.camera_from_world, world_from_object);
        let rendering = prepared
            .render_depth(&view.camera, &cfo, settings.threshold)
            .map_err(|cause| FitError::Render { iteration, cause })?;
        let dl = depth_loss(&rendering, &view.depth)
            .map_err(|cause| FitError::Loss { iteration, cause })?;
        let mut weighted: Vec<f64> = dl
            .grad_depth
            .iter()
            .map(|g| g * settings.depth_weight)
            .collect();
        if let Some(free) = view
            .free_space
            .as_ref()
            .filter(|_| settings.free_space_weight > 0.0)
        {
            let fl = free_space_loss(
                &rendering,
                free,
                view.points.len(),
                settings.free_space_margin,
            )
            .map_err(|cause| FitError::Loss { iteration, cause })?;
            loss += settings.free_space_weight * fl.loss;
            for (w, g) in weighted.iter_mut().zip(&fl.grad_depth) {
                *w += settings.free_space_weight * g;
            }
        }
        let gp = rendering
            .accumulate_backward(
                sdf,
                &view.camera,
                &cfo,
                &weighted,
                &settings.render,
                &mut grad_sdf,
            )
            .map_err(|cause| FitError::Render { iteration, cause })?;
        let sl = accumulate_sdf_loss_with(
            sdf,
            &view.points,
            &cfo,
            settings.sdf_weight,
            settings.outside_points,
            &mut grad_sdf,
        )
        .map_err(|cause| FitError::Loss { iteration, cause })?;
        loss += settings.depth_weight * dl.loss + settings.sdf_weight * sl.loss;
        pose.add_scaled(&pose_gradient_to_world(&gp, &view.camera_from_world), 1.0);
        pose.add_scaled(
            &pose_gradient_to_world(&sl.pose, &view.camera_from_world),
            1.0,
        );
    }
    Ok(Evaluation {
        loss,
        pose,
        grad_sdf,
    })
}

impl FitSettings {
    /// The free-space margin when the free-space term is on (weight > 0), for [`residuals`].
    pub fn free_space_term(&self) -> Option<f64> {
        (self.free_space_weight > 0.0).then_some(self.free_space_margin)
    }
}

/// The weighted value of the support terms.
fn support_value(loss: &SupportLoss, settings: &FitSettings) -> f64 {
    settings.support_weight * loss.penetration_m
        + settings.contact_weight * loss.gap_m.map_or(0.0, f64::abs)
}

/// Residuals of every view for a decoded shape and pose. `free_space_margin` (see
/// [`FitSettings::free_space_margin`]) counts the free-space fraction of views that have a free-space
/// depth; `None` (the term switched off) leaves it 0.
pub fn residuals(
    sdf: &crate::shape::SdfGrid,
    views: &[FitView],
    world_from_object: &Similarity,
    threshold: f64,
    free_space_margin: Option<f64>,
) -> Result<Vec<ViewResidual>, FitError> {
    let prepared = PreparedGrid::new(sdf);
    // The SDF loss's gradient is not needed here: one scratch buffer serves every view.
    let mut scratch = vec![0.0f32; sdf.values().len()];
    views
        .iter()
        .map(|view| {
            let cfo = camera_from_object(&view.camera_from_world, world_from_object);
            let rendering = prepared
                .render_depth(&view.camera, &cfo, threshold)
                .map_err(|cause| FitError::Render {
                    iteration: 0,
                    cause,
                })?;
            let dl = depth_loss(&rendering, &view.depth).map_err(|cause| FitError::Loss {
                iteration: 0,
                cause,
            })?;
            let sl = accumulate_sdf_loss(sdf, &view.points, &cfo, 1.0, &mut scratch).map_err(
                |cause| FitError::Loss {
                    iteration: 0,
                    cause,
                },
            )?;
            let inl = inlier_count(&rendering, &view.depth).map_err(|cause| FitError::Loss {
                iteration: 0,
                cause,
            })?;
            let free_space_fraction = match (&view.free_space, free_space_margin) {
                (Some(free), Some(free_space_margin)) => {
                    let fl = free_space_loss(&rendering, free, 1, free_space_margin).map_err(
                        |cause| FitError::Loss {
                            iteration: 0,
                            cause,
                        },
                    )?;
                    fl.violations as f64 / view.points.len().max(1) as f64
                }
                _ => 0.0,
            };
            Ok(ViewResidual {
                depth_loss: dl.loss,
                overlap: dl.overlap,
                sdf_loss: sl.loss,
                inlier_fraction: inl.fraction(),
                free_space_fraction,
            })
        })
        .collect()
}

/// The optimizer of one object: its variables and Adam states. [`fit_object`] runs it; it is public so that
/// callers (and the benchmarks) can drive single iterations.
pub struct Optimizer<'a> {
    decoder: &'a FastDecoder,
    views: &'a [FitView],
    support: Option<Plane>,
    upright: Option<Vector3<f64>>,
    settings: FitSettings,
    position: Vector3<f64>,
    orientation: Vector4<f64>,
    /// Geometric-mean scale, metres ([`cube_scale`] gives the cube's).
    scale: f64,
    latent: [f32; LATENT_SIZE],
    log_aspect: f64,
    adam: [Adam; 5],
    fixed_shape: Option<crate::shape::SdfGrid>,
    /// The decoder's expansion in use and the shape iterations since it was made.
    linearized: Option<Box<Linearization>>,
    /// The scale is held (not stepped) while set.
    scale_held: bool,
    iteration: usize,
}

/// The decoder's expansion that an optimizer decodes by, and how many shape iterations have used it.
struct Linearization {
    decoder: LinearizedDecoder,
    used: usize,
}

/// How one iteration back-propagates into the latent.
enum LatentBackward {
    /// Through the decoder pass of this iteration.
    Exact(Box<crate::shape::DecoderTape>),
    /// Through the expansion this iteration decoded by (the optimizer keeps it again afterwards).
    Linearized(Box<Linearization>),
}

impl<'a> Optimizer<'a> {
    /// An optimizer starting at `initial`.
    pub fn new(
        decoder: &'a FastDecoder,
        views: &'a [FitView],
        initial: &FitState,
        settings: &FitSettings,
    ) -> Result<Self, FitError> {
        if views.is_empty() {
            return Err(FitError::NoViews);
        }
        let fixed_shape = if settings.shape_optimization {
            None
        } else {
            Some(initial.shape(decoder).map_err(|cause| FitError::Decoder {
                iteration: 0,
                cause,
            })?)
        };
        Ok(Self {
            decoder,
            views,
            support: None,
            upright: None,
            settings: *settings,
            position: initial.world_from_object.isometry.translation.vector,
            orientation: initial
                .world_from_object
                .isometry
                .rotation
                .into_inner()
                .coords,
            scale: initial.world_from_object.scale / cube_scale(1.0, initial.log_aspect),
            latent: initial.latent,
            log_aspect: initial.log_aspect,
            adam: [
                Adam::new(settings.lr_position, &[3]),
                Adam::new(settings.lr_orientation, &[4]),
                Adam::new(settings.lr_scale, &[1]),
                Adam::new(settings.lr_latent, &[LATENT_SIZE]),
                Adam::new(settings.lr_aspect, &[1]),
            ],
            fixed_shape,
            linearized: None,
            scale_held: false,
            iteration: 0,
        })
    }

    /// The same optimizer with the support terms: the object rests on `plane` (world frame, unit normal
    /// pointing up), may not cross it and should touch it.
    pub fn with_support(mut self, plane: Plane) -> Self {
        self.support = Some(plane);
        self
    }

    /// The same optimizer with the scene's constraints (support terms, upright term).
    pub fn with_constraints(mut self, scene: &SceneConstraints) -> Self {
        self.support = scene.support;
        self.upright = scene.up;
        self
    }

    /// Continues on other views of the same object (another resolution of them: [`super::pyramid`]),
    /// keeping the variables and the Adam moments.
    pub fn set_views(&mut self, views: &'a [FitView]) -> Result<(), FitError> {
        if views.is_empty() {
            return Err(FitError::NoViews);
        }
        self.views = views;
        Ok(())
    }

    /// Holds the scale at its current value (`true`) or lets it be optimized again.
    pub fn hold_scale(&mut self, held: bool) {
        self.scale_held = held;
    }

    /// From the next iteration on, linearizes the decoder every `every` shape iterations (0 or 1: the exact
    /// decoder at every iteration), keeping the variables and the Adam moments.
    pub fn set_relinearize_every(&mut self, every: usize) {
        self.settings.relinearize_every = every;
        self.linearized = None;
    }

    /// Switches the latent's optimization on or off, keeping the other variables and the Adam moments. Off
    /// decodes the current latent once and fits the pose against that shape (no decode per iteration).
    pub fn set_shape_optimization(&mut self, on: bool) -> Result<(), FitError> {
        self.settings.shape_optimization = on;
        self.linearized = None;
        self.fixed_shape = if on {
            None
        } else {
            Some(
                self.state()
                    .shape(self.decoder)
                    .map_err(|cause| FitError::Decoder {
                        iteration: self.iteration,
                        cause,
                    })?,
            )
        };
        Ok(())
    }

    /// Iterations taken so far.
    pub fn iterations(&self) -> usize {
        self.iteration
    }

    /// Every current view's residuals at the current variables (one decode, one render per view).
    pub fn residuals(&self) -> Result<Vec<ViewResidual>, FitError> {
        Ok(self.residuals_and_support(false)?.0)
    }

    /// The current latent's grid: the fixed shape of a pose-only fit, else one exact decode.
    fn current_shape(&self) -> Result<std::borrow::Cow<'_, crate::shape::SdfGrid>, FitError> {
        match &self.fixed_shape {
            Some(sdf) => Ok(std::borrow::Cow::Borrowed(sdf)),
            None => self
                .state()
                .shape(self.decoder)
                .map(std::borrow::Cow::Owned)
                .map_err(|cause| FitError::Decoder {
                    iteration: self.iteration,
                    cause,
                }),
        }
    }

    /// [`Self::residuals`] and, with a support plane and `with_support`, where the object lies against it
    /// (both from one decode).
    pub fn residuals_and_support(
        &self,
        with_support: bool,
    ) -> Result<(Vec<ViewResidual>, SupportExtent), FitError> {
        let state = self.state();
        let sdf = self.current_shape()?;
        let sdf = sdf.as_ref();
        let level = self.settings.support_level;
        let extent = match self.support.as_ref().filter(|_| with_support) {
            Some(plane) => SupportExtent {
                gap_m: support_gap(sdf, &state.world_from_object, plane, level),
                top_m: super::support::top_height(sdf, &state.world_from_object, plane, level),
            },
            None => SupportExtent::default(),
        };
        let views = residuals(
            sdf,
            self.views,
            &state.world_from_object,
            self.settings.threshold,
            self.settings.free_space_term(),
        )?;
        Ok((views, extent))
    }

    /// The current variables.
    pub fn state(&self) -> FitState {
        FitState {
            world_from_object: self.world_from_object(),
            latent: self.latent,
            log_aspect: self.log_aspect,
        }
    }

    /// The current pose, with the cube's scale.
    fn world_from_object(&self) -> Similarity {
        similarity(
            &self.position,
            &self.orientation,
            cube_scale(self.scale, self.log_aspect),
        )
    }

    /// Whether the aspect is stepped: with the shape, at a positive rate.
    fn aspect_free(&self) -> bool {
        self.settings.shape_optimization && self.settings.lr_aspect > 0.0
    }

    /// This iteration's grid of the current latent: by the exact decoder, or by its expansion (made anew
    /// every [`FitSettings::relinearize_every`] shape iterations).
    fn decode(
        &mut self,
    ) -> Result<(crate::shape::SdfGrid, LatentBackward), crate::shape::FastDecoderError> {
        let every = self.settings.relinearize_every;
        if every <= 1 {
            let (sdf, tape) = self.decoder.forward_with_tape(&self.latent)?;
            return Ok((sdf, LatentBackward::Exact(Box::new(tape))));
        }
        if let Some(mut lin) = self.linearized.take().filter(|l| l.used < every) {
            lin.used += 1;
            let sdf = self.decoder.decode_linearized(&lin.decoder, &self.latent)?;
            return Ok((sdf, LatentBackward::Linearized(lin)));
        }
        let (sdf, decoder) = self.decoder.linearize(&self.latent)?;
        let lin = Box::new(Linearization { decoder, used: 1 });
        Ok((sdf, LatentBackward::Linearized(lin)))
    }

    /// One iteration: decode, render and score every view, back-propagate, one Adam step per group,
    /// renormalize the quaternion. Returns the weighted loss before the step.
    pub fn step(&mut self) -> Result<f64, FitError> {
        self.iteration += 1;
        let iteration = self.iteration;
        let world_from_object = self.world_from_object();
        // A fixed shape is borrowed, not copied: the pose-only iterations decode nothing.
        let decoded;
        let (sdf, backward) = match &self.fixed_shape {
            Some(sdf) => (sdf, None),
            None => {
                let (sdf, backward) = self
                    .decode()
                    .map_err(|cause| FitError::Decoder { iteration, cause })?;
                decoded = sdf;
                (&decoded, Some(backward))
            }
        };
        // A decoded latent is stretched to the aspect (a fixed shape already is); the losses see the
        // stretched grid, and its gradient goes back through the stretch.
        let aspect_free = self.aspect_free() && backward.is_some();
        let through_stretch = aspect_free || (backward.is_some() && self.log_aspect != 0.0);
        let stretched_grid;
        let shape = if backward.is_some() && self.log_aspect != 0.0 {
            stretched_grid = crate::shape::aspect::stretch(sdf, self.log_aspect);
            &stretched_grid
        } else {
            sdf
        };
        let mut eval = evaluate(
            shape,
            self.views,
            self.support.as_ref(),
            &world_from_object,
            &self.settings,
            iteration,
        )?;
        if let Some(up) = self.upright.filter(|_| self.settings.upright_weight > 0.0) {
            let q = world_from_object.isometry.rotation.into_inner().coords;
            let (loss, grad) = super::upright::upright_loss(&q, &up, self.settings.upright_weight);
            eval.loss += loss;
            eval.pose.orientation += grad;
        }
        let mut grad_aspect = if through_stretch {
            crate::shape::aspect::backward(sdf, self.log_aspect, &mut eval.grad_sdf)
        } else {
            0.0
        };
        let cube = world_from_object.scale;
        if aspect_free {
            let a = self.log_aspect;
            eval.loss += self.settings.aspect_prior_weight * a * a;
            // The cube follows the aspect (cube_scale): d(cube)/da = cube·sign(a)/2.
            grad_aspect +=
                2.0 * self.settings.aspect_prior_weight * a + eval.pose.scale * cube * half_sign(a);
        }
        if !eval.loss.is_finite() {
            return Err(FitError::Diverged {
                iteration,
                loss: eval.loss,
            });
        }
        let diverged = || FitError::Diverged {
            iteration,
            loss: eval.loss,
        };
        let to32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
        // The renderer's quaternion gradient is taken at |q| = 1; for q̃ it is divided by |q̃|.
        let qn = self.orientation.norm();
        let grad_q: Vec<f64> = eval.pose.orientation.iter().map(|g| g / qn).collect();
        let step = |adam: &mut Adam, values: &mut [f64], grads: Vec<f32>| -> Result<(), FitError> {
            let mut v32: Vec<f32> = values.iter().map(|&x| x as f32).collect();
            adam.update(&mut [&mut v32], &[&grads])
                .map_err(|_| diverged())?;
            for (dst, src) in values.iter_mut().zip(v32) {
                *dst = src as f64;
            }
            Ok(())
        };
        let [adam_p, adam_q, adam_s, adam_z, adam_a] = &mut self.adam;
        step(
            adam_p,
            self.position.as_mut_slice(),
            to32(eval.pose.position.as_slice()),
        )?;
        step(adam_q, self.orientation.as_mut_slice(), to32(&grad_q))?;
        if !self.scale_held {
            let mut s = [self.scale];
            // dL/d(geometric-mean scale) = dL/d(cube) · cube / geo.
            step(
                adam_s,
                &mut s,
                vec![(eval.pose.scale * cube / self.scale) as f32],
            )?;
            self.scale = s[0];
        }
        if aspect_free {
            let mut a = [self.log_aspect];
            step(adam_a, &mut a, vec![grad_aspect as f32])?;
            let max = crate::shape::aspect::MAX_LOG_ASPECT;
            self.log_aspect = a[0].clamp(-max, max);
        }
        if let Some(backward) = backward {
            let grad_z = match backward {
                LatentBackward::Exact(tape) => self.decoder.backward(&tape, &eval.grad_sdf),
                LatentBackward::Linearized(lin) => {
                    let g = self
                        .decoder
                        .backward_linearized(&lin.decoder, &eval.grad_sdf);
                    self.linearized = Some(lin);
                    g
                }
            }
            .map_err(|cause| FitError::Decoder { iteration, cause })?;
            adam_z
                .update(&mut [&mut self.latent], &[&grad_z])
                .map_err(|_| diverged())?;
        }
        let n = self.orientation.norm();
        if !(n.is_finite()
            && n > 0.0
            && self.scale.is_finite()
            && self.scale > 0.0
            && self.log_aspect.is_finite()
            && self.position.iter().all(|v| v.is_finite()))
        {
            return Err(diverged());
        }
        self.orientation /= n;
        Ok(eval.loss)
    }
}

/// Optimizes `initial` against `views` (method §5.2) and reports the residuals of every view at the result.
pub fn fit_object(
    decoder: &FastDecoder,
    views: &[FitView],
    initial: &FitState,
    settings: &FitSettings,
) -> Result<FitResult, FitError> {
    fit_object_on(
        decoder,
        views,
        &SceneConstraints::default(),
        initial,
        settings,
    )
}

/// [`fit_object`] with the scene's constraints: the support terms for an object resting on a plane, the
/// upright term for one standing along an up direction.
pub fn fit_object_on(
    decoder: &FastDecoder,
    views: &[FitView],
    scene: &SceneConstraints,
    initial: &FitState,
    settings: &FitSettings,
) -> Result<FitResult, FitError> {
    let optimizer = Optimizer::new(decoder, views, initial, settings)?.with_constraints(scene);
    let mut optimizer = optimizer;
    let losses = (0..settings.iterations)
        .map(|_| optimizer.step())
        .collect::<Result<Vec<f64>, _>>()?;
    let state = optimizer.state();
    let sdf = state.shape(decoder).map_err(|cause| FitError::Decoder {
        iteration: settings.iterations,
        cause,
    })?;
    let residuals = residuals(
        &sdf,
        views,
        &state.world_from_object,
        settings.threshold,
        settings.free_space_term(),
    )?;
    Ok(FitResult {
        state,
        losses,
        residuals,
    })
}
