//! Configuration: serde structs loaded from TOML (unknown keys rejected), the `paper` and `tiny`
//! presets, and dotted command-line overrides (`--set train.lr=1e-4`).

mod choices;
pub(crate) use choices::choice;

use crate::error::{Error, Result};
pub use choices::{
    Contention, Crop, Dataset, FrameCodec, Group, IndoorPairs, IntrinsicsModel, LearnerPriority, LrSchedule, Method, Mixing, Mode, Motion,
    Network, OnlineBatchNorm, Policy, Precision, PretrainGroups, RegUpdate, ReplayPool, ReplayStepDt, ReversePose, SfmScale, SmoothEdges,
    StereoInput, Texture, TrackerInit, TrackerSource,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The smallest input side, pixels: the encoder downsamples by 32 and the decoder's reflection
/// padding needs at least 2 pixels at the coarsest scale (a 32-pixel side fails in libtorch).
pub const MIN_INPUT_SIDE: u32 = 64;

/// The most CPU threads `runtime.threads` may ask for: beyond this libgomp fails to spawn them
/// (100000 was seen to die after 678), and no 2026 machine has more cores.
pub const MAX_THREADS: usize = 1024;

/// The whole configuration of a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Name of the preset this config started from (informative).
    pub preset: String,
    /// Master seed: every random draw derives from it.
    pub seed: u64,
    /// Stereo or SfM.
    pub mode: Mode,
    /// Data and splits.
    pub data: DataConfig,
    /// Networks.
    pub model: ModelConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Pre-training.
    pub pretrain: PretrainConfig,
    /// Online continual learning.
    pub online: OnlineConfig,
    /// Evaluation protocol.
    pub eval: EvalConfig,
    /// Device and threads.
    pub runtime: RuntimeConfig,
    /// Deployment (`coudepth stream`).
    #[serde(default)]
    pub stream: StreamConfig,
}

/// Deployment: learning while deployed on a live or recorded stream (`coudepth stream`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StreamConfig {
    /// `every` (learn on every frame; the input waits), `latest` (infer every frame, learn on the
    /// newest one), `infer-only`, or `async` (inference on its own thread from the latest
    /// published weights, never waiting for a learning step; the learner trains on the newest
    /// frame meanwhile). Frames are dropped only from live or `fps`-paced sources.
    pub policy: Policy,
    /// Decoded frames buffered between the reader thread and the learner.
    pub queue: usize,
    /// Pace a recorded source at this many frames per second like a camera (0 = as fast as the
    /// policy lets it run).
    pub fps: f64,
    /// Save the whole learner state every this many learning steps (and on SIGINT/SIGTERM and
    /// at the end).
    pub save_every: usize,
    /// Refuse an update whose loss is above μ + k·σ of the loss tracker…
    pub guard_sigma: f64,
    /// …and above this absolute loss.
    pub guard_cap: f64,
    /// After this many refused updates in a row, roll back to the last saved state.
    pub rollback_after: usize,
    /// Policy `async`: publish the learner's weights to the inference thread every this many
    /// learning steps.
    #[serde(default = "one_step")]
    pub publish_every: usize,
    /// Policy `async`: the learner thread's scheduling priority on Linux. `idle` (the default):
    /// it trains only in the CPU time inference leaves, so learning does not slow depth; `low`
    /// (nice 19) or `equal`. Ignored on other systems and by the other policies.
    #[serde(default = "idle_learner")]
    pub learner_priority: LearnerPriority,
}

fn one_step() -> usize {
    1
}

fn idle_learner() -> LearnerPriority {
    LearnerPriority::Idle
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig {
            policy: Policy::Every,
            queue: 8,
            fps: 0.0,
            save_every: 50,
            guard_sigma: 6.0,
            guard_cap: 1.0,
            rollback_after: 5,
            publish_every: 1,
            learner_priority: LearnerPriority::Idle,
        }
    }
}

/// Data source, resolution and split sizes.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// `synthetic` (the embedded world) or `real` (the groups read KITTI / NYU / virtual KITTI 2
    /// from `kitti_root`, `nyu_root`, `vkitti_root`).
    pub dataset: Dataset,
    /// Network input height, pixels (multiple of 32).
    pub height: u32,
    /// Network input width, pixels (multiple of 32).
    pub width: u32,
    /// Frames per synthetic sequence.
    pub frames_per_sequence: usize,
    /// Sequences per pre-training domain.
    pub pretrain_sequences: usize,
    /// Sequences per online domain (streamed in order).
    pub online_sequences: usize,
    /// Test sequences per domain (scenes never trained on).
    pub test_sequences: usize,
    /// Every `test_stride`-th frame of a test sequence is a test frame.
    pub test_stride: usize,
    /// SfM pairs of the outdoor groups are frames (t, t + frame_gap) (1 = consecutive; larger
    /// gaps give forward driving enough parallax at small resolutions).
    pub frame_gap: usize,
    /// The same for the indoor group.
    pub frame_gap_indoor: usize,
    /// Synthetic world: amplitude (radians) of an extra pitch, yaw and roll oscillation of the
    /// camera (1.3–2.3 rad/s, a hand-held or loosely mounted camera). Rotation is what makes
    /// the intrinsics observable from motion (Gordon et al. 2019); 0 = off (default).
    #[serde(default)]
    pub camera_shake: f64,
    /// Synthetic world: surface texture (`rich`, the default, or `flat`, the world before
    /// issue 17; configs written without the field read as `rich`).
    #[serde(default = "default_texture")]
    pub texture: Texture,
    /// Synthetic world: how the camera moves (`steady`, the default, or `rich`: lane changes,
    /// pitching ground and roll outdoors, pan, tilt and roll indoors); configs written without
    /// the field read as `steady`.
    #[serde(default = "default_motion")]
    pub motion: Motion,
    /// Synthetic world, SfM: indoor pairs as filmed (`video`, the default) or weakly
    /// `rectified` (the pair's rotation removed, as in the rectified NYU v2 of Bian et al.
    /// 2020); configs written without the field read as `video`.
    #[serde(default = "default_indoor_pairs")]
    pub indoor_pairs: IndoorPairs,
    /// The group trained online (`outdoor`, `indoor` or `weather`).
    pub online_group: Group,
    /// The other pre-training group (NDP is measured on it).
    pub other_group: Group,
    /// What pre-training trains on: `both` groups (default) or the `other` group only. Replay
    /// and the tracker's calibration use the pre-training groups.
    #[serde(default = "both")]
    pub pretrain_groups: PretrainGroups,
    /// With `dataset = "real"`: KITTI raw root (the `outdoor` group).
    #[serde(default, with = "choices::optional_path")]
    pub kitti_root: Option<PathBuf>,
    /// The Eigen test split file (monodepth2's `splits/eigen/test_files.txt`): its frames are the
    /// KITTI test set and are excluded from training.
    #[serde(default, with = "choices::optional_path")]
    pub kitti_eigen_list: Option<PathBuf>,
    /// Precomputed KITTI ground truth instead of projecting the velodyne scans, per camera:
    /// `<dir>/<drive>/proj_depth/groundtruth/image_0N/<frame>.png` (KITTI depth) or
    /// `<dir>/<drive>/image_0N/<frame>.npy|.png`; `<dir>/<drive>/<frame>.npy|.png` is camera 2's.
    /// A camera without its own file keeps its scan projection.
    #[serde(default, with = "choices::optional_path")]
    pub kitti_gt: Option<PathBuf>,
    /// SC-SfMLearner dump of KITTI (`<drive>_02/*.jpg` + `cam.txt`) for SfM training frames.
    #[serde(default, with = "choices::optional_path")]
    pub kitti_sfm_root: Option<PathBuf>,
    /// A category list in the shipped format (empty = the shipped list).
    #[serde(default, with = "choices::optional_path")]
    pub kitti_categories: Option<PathBuf>,
    /// Virtual KITTI 2 root (the `weather` group).
    #[serde(default, with = "choices::optional_path")]
    pub vkitti_root: Option<PathBuf>,
    /// Rectified NYU v2 root (the `indoor` group): `train/<scene>/` folders and `test/`.
    #[serde(default, with = "choices::optional_path")]
    pub nyu_root: Option<PathBuf>,
    /// Use at most this many frames per drive / sequence of a real dataset (0 = all).
    #[serde(default)]
    pub max_frames_per_sequence: usize,
    /// The synthetic online stream's domains in this order (names as `coudepth synth --list`
    /// prints them, each one of the online group's online domains or a look of one of its scene
    /// families, e.g. `kitchen-night`, each at most once); empty = the group's order. A domain
    /// keeps its scenes whatever its place, so a reordered stream shows the same frames in
    /// another order; a look variant has scenes of its own and is not in the test sets. Checked
    /// when the stream is built (`data::splits::check_online_order`).
    #[serde(default)]
    pub online_order: Vec<String>,
}

fn default_precision() -> Precision {
    Precision::Auto
}

/// Network shapes.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `resnet18` (the proposed network) or `diffnet` (HRNet encoder + DiffNet decoder, pose
    /// network with CBAM blocks; the paper's comparison network, METHOD.md §1.3).
    pub network: Network,
    /// Shape of the HRNet encoder when `network = "diffnet"`.
    #[serde(default)]
    pub hrnet: HrnetConfig,
    /// Encoder channels of the stem and the four ResNet stages (paper: 64, 64, 128, 256, 512).
    pub encoder_channels: Vec<i64>,
    /// BasicBlocks per stage (paper: 2, 2, 2, 2).
    pub encoder_blocks: Vec<usize>,
    /// Decoder channels per scale 0..4 (paper: 16, 32, 64, 128, 256).
    pub decoder_channels: Vec<i64>,
    /// Also build the unused scale 1–3 heads (the authors' decoder has them; for the parameter count).
    pub unused_heads: bool,
    /// `auto` (default: what is fastest on the device, [`crate::device::resolve_precision`]),
    /// `fp32`, `bf16` (convolutions in bfloat16 with fp32 master weights, autocast-style; fast
    /// on CPUs with AMX / AVX512-BF16, refused on CPUs without), or `bf16-forced` (bf16 even
    /// where it is emulated).
    #[serde(default = "default_precision")]
    pub precision: Precision,
    /// Maximum stereo disparity as a fraction of the width (paper: 0.3).
    pub stereo_max_disp: f64,
    /// Stereo network input: `concat` (the paper's 6 channels, default) or `correlation`
    /// (plus a learned-feature correlation volume, [`crate::model::correlation`]).
    #[serde(default = "default_stereo_input")]
    pub stereo_input: StereoInput,
    /// Stereo: the disparity (width fraction) the network starts at, by its head's bias
    /// (`bias = logit(init / stereo_max_disp)`); unset = the library's default initialisation
    /// (sigmoid ≈ 0.5 · max, 14 px at W = 96), except with `stereo_input = "correlation"`,
    /// which starts at [`CORRELATION_INIT_DISP`] (without it that network collapsed to a
    /// spatially constant disparity within 20 steps at seed 0).
    #[serde(default)]
    pub stereo_init_disp: Option<f64>,
    /// Optional ImageNet ResNet18 weights (`.safetensors`, torchvision names); empty = none.
    #[serde(with = "choices::optional_path")]
    pub imagenet_weights: Option<PathBuf>,
    /// Width of the pose network's head (paper: 256).
    pub pose_head_channels: i64,
    /// SfM: learn the intrinsics (Gordon et al.); false = use the dataset's.
    pub learn_intrinsics: bool,
    /// SfM: learn the camera motion with the pose network (the paper; default); false = warp
    /// with the data's own `t_from_t1` (the synthetic world's exact poses, or a robot's
    /// odometry), which makes the depth metric. For telling a depth network that cannot learn
    /// from a pose network that cannot (issue 17); the pose network still runs for learned K.
    #[serde(default = "yes")]
    pub learn_pose: bool,
    /// SfM: multiplier of the four raw intrinsics outputs before their mappings (1 = Gordon et
    /// al. and METHOD.md). Smaller values slow the intrinsics' learning relative to the pose,
    /// as the 0.01 on the pose outputs does.
    #[serde(default = "one")]
    pub intrinsics_scale: f64,
    /// SfM, learned intrinsics: predicted per pair by the pose network's head (`pair`, the
    /// default) or one learned K for the camera (`camera`); configs written without the field
    /// read as `pair`.
    #[serde(default = "default_intrinsics_model")]
    pub intrinsics_model: IntrinsicsModel,
    /// SfM, learned intrinsics: the focal lengths `[fx/W, fy/H]` they start at (a prior from
    /// the lens and the resize, e.g. a datasheet's field of view); unset = Gordon et al.'s
    /// softplus(0) = ln 2 for both (METHOD.md §1.2). Applied as a bias inside the softplus, so
    /// the mapping's range and gradient are otherwise the same.
    #[serde(default)]
    pub focal_init: Option<[f64; 2]>,
    /// SfM: the factor on the pose network's three raw translation outputs (METHOD.md §1.2:
    /// 0.01, as on the rotation). The warps see only translation / depth, so this sets at
    /// which depth scale a small raw output suffices: with 0.01 the depth network's output
    /// is pushed against its range's near end (10·sigmoid + 0.01 ≤ 10.01, depth ≥ 0.1) and
    /// its sigmoid saturates there (issue 17).
    #[serde(default = "default_translation_scale")]
    pub pose_translation_scale: f64,
    /// SfM: how the warps take the depth network's scale (`free`, the default; `pair-mean`:
    /// Wang et al. 2018's normalisation).
    #[serde(default = "default_sfm_scale")]
    pub sfm_scale: SfmScale,
    /// SfM: where the reverse pose comes from (`network`, the default: a second, independent
    /// pass, METHOD.md §1.2; `inverse`: the forward pose inverted).
    #[serde(default = "default_reverse_pose")]
    pub reverse_pose: ReversePose,
}

fn default_translation_scale() -> f64 {
    0.01
}

fn default_sfm_scale() -> SfmScale {
    SfmScale::Free
}

fn default_reverse_pose() -> ReversePose {
    ReversePose::Network
}

fn default_intrinsics_model() -> IntrinsicsModel {
    IntrinsicsModel::Pair
}

fn one() -> f64 {
    1.0
}

/// The starting disparity (width fraction) of the correlation network when
/// `model.stereo_init_disp` is unset: 2 % of the width, 1.9 px at W = 96 (the synthetic outdoor
/// scenes' disparities are mostly 1–6 px there).
pub const CORRELATION_INIT_DISP: f64 = 0.02;

impl ModelConfig {
    /// `stereo_init_disp`, or [`CORRELATION_INIT_DISP`] for the correlation input when unset.
    pub fn resolved_stereo_init_disp(&self) -> Option<f64> {
        match (self.stereo_init_disp, self.stereo_input) {
            (Some(d), _) => Some(d),
            (None, StereoInput::Correlation) => Some(CORRELATION_INIT_DISP),
            (None, StereoInput::Concat) => None,
        }
    }
}

/// The HRNet encoder of DiffNet (Wang et al. 2020): a stem of two stride-2 3×3 convolutions,
/// stage 1 of bottleneck blocks, then stages 2–4 with 2, 3, 4 parallel branches of width
/// w, 2w, 4w, 8w at H/4 … H/32, fused after every module. HRNet-18: w = 18, stem 64, 4 blocks
/// per branch, 1 / 4 / 3 modules in stages 2 / 3 / 4.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HrnetConfig {
    /// Width w of the highest-resolution branch (HRNet-18: 18).
    pub width: i64,
    /// Stem channels; stage 1's bottlenecks have this many planes (×4 out) (HRNet: 64).
    pub stem: i64,
    /// Blocks per branch and in stage 1 (HRNet: 4).
    pub blocks: usize,
    /// Modules of stages 2, 3, 4 (HRNet: 1, 4, 3).
    pub modules: Vec<usize>,
}

impl Default for HrnetConfig {
    fn default() -> Self {
        HrnetConfig { width: 18, stem: 64, blocks: 4, modules: vec![1, 4, 3] }
    }
}

/// Self-supervised loss weights.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// β_p, the L1 weight of the photometric term.
    pub l1_weight: f64,
    /// β_ss, the SSIM weight of the photometric term.
    pub ssim_weight: f64,
    /// β_s, the smoothness weight.
    pub smooth_weight: f64,
    /// Which image gives the stereo smoothness edge weights: `left` (METHOD.md) or `target`
    /// (the reconstructed view, on whose grid the disparity lives).
    pub stereo_smooth_edges: SmoothEdges,
    /// SfM smoothness weight β_s in pre-training (paper: 0.001).
    pub sfm_smooth_pretrain: f64,
    /// SfM smoothness weight β_s online (paper: 0.1).
    pub sfm_smooth_online: f64,
    /// SfM: the authors' smoothness on depth with depth-derived weights (a bug kept as option).
    pub sfm_smooth_on_depth: bool,
    /// SfM: monodepth2's auto-mask (METHOD.md §2.3, default on); off keeps every pixel that
    /// projects inside the reference image (an ablation).
    #[serde(default = "yes")]
    pub sfm_auto_mask: bool,
    /// SfM: the geometry-consistency term and its self-discovered weight (default on); off gives
    /// weight 1 and no geometry term (an ablation).
    #[serde(default = "yes")]
    pub sfm_geometry: bool,
    /// SfM pre-training: steps over which the geometry term and its self-discovered weight ramp
    /// linearly from 0 to full (0 = full from the first step, METHOD.md). Online learning always
    /// uses the full term.
    #[serde(default)]
    pub sfm_geometry_warmup: u64,
    /// monodepth2's multi-scale loss, stereo and SfM (disparities at full, 1/2, 1/4 and 1/8
    /// resolution, each upsampled to full resolution for its warp and photometric term — for
    /// SfM also its auto-mask and geometry term — smoothness weighed 1/2^s; ResNet decoder
    /// only). Default off: the paper's loss is single-scale.
    #[serde(default)]
    pub multi_scale: bool,
    /// Stereo: leave out of the photometric term the right-view pixels whose match in the left
    /// view is hidden behind a nearer pixel of the same row or lies outside the image, by the
    /// current (detached) disparity ([`crate::loss::stereo::visible_in_left`]). Default off: the
    /// paper's photometric term covers the whole image.
    #[serde(default)]
    pub stereo_occlusion_mask: bool,
}

fn both() -> PretrainGroups {
    PretrainGroups::Both
}

fn balanced() -> ReplayPool {
    ReplayPool::Balanced
}

fn yes() -> bool {
    true
}

/// Pre-training schedule.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PretrainConfig {
    /// Epochs over the pre-training set.
    pub epochs: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam β1.
    pub beta1: f64,
    /// Adam β2.
    pub beta2: f64,
    /// Save a checkpoint every this many steps (0 = only per epoch).
    pub checkpoint_every: usize,
    /// Learning-rate schedule: `constant`, or `step` (monodepth2's: ×0.1 for the last quarter
    /// of the steps).
    #[serde(default = "default_lr_schedule")]
    pub lr_schedule: LrSchedule,
    /// Probability that a training sample is left–right mirrored, drawn per sample from the
    /// run's seed. Stereo: the views are swapped too (`flip(right)` becomes the left view,
    /// `flip(left)` the right one: a valid rectified pair of a mirrored world). SfM: both
    /// frames mirrored, frame order kept, and the learned K's principal point mirrored for
    /// that pair (`cx → W − 1 − cx`). 0 = off.
    #[serde(default)]
    pub flip_probability: f64,
    /// Probability that a training sample's network input is colour-jittered (monodepth2's
    /// augmentation: brightness, contrast and saturation ×[0.8, 1.2), hue ±0.1 turn, one draw
    /// per sample for all its images, [`crate::data::augment::ColourJitter`]), drawn from the
    /// run's seed and step. The loss still compares the un-jittered images. 0 = off.
    #[serde(default)]
    pub colour_jitter_probability: f64,
    /// Seed of the networks' initial weights (libtorch's generator) when it should differ
    /// from the top-level `seed`, which also builds the world and orders the samples: several
    /// pre-trainings on one world, to tell a setting's effect from the spread of one training
    /// path. Unset (default): the top-level `seed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_seed: Option<u64>,
}

fn default_stereo_input() -> StereoInput {
    StereoInput::Concat
}

fn default_indoor_pairs() -> IndoorPairs {
    IndoorPairs::Video
}

fn default_motion() -> Motion {
    Motion::Steady
}

fn default_texture() -> Texture {
    Texture::Rich
}

fn default_lr_schedule() -> LrSchedule {
    LrSchedule::Constant
}

/// Online continual learning (METHOD.md §3–4).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OnlineConfig {
    /// `ft`, `comoda`, `reg`, `rep` or `prop`.
    pub method: Method,
    /// Seed of the online run's generator (replay draws, coin flips, evictions); the scenes
    /// depend on the top-level `seed` only, so runs with different online seeds see the same data.
    pub seed: u64,
    /// `coin` (a coin flip picks the online or a replay sample; authors' code) or `batch`
    /// (the online sample plus `replay_k` replay samples in one batch).
    pub mixing: Mixing,
    /// Probability of a replay step under coin-flip mixing (0.5).
    pub replay_probability: f64,
    /// Replay samples per step under batch mixing.
    pub replay_k: usize,
    /// How a replay draw from the pre-training set weighs its groups: `balanced` (each group
    /// equally often, the authors' 50/50; default) or `proportional` (by group size).
    #[serde(default = "balanced")]
    pub replay_pool: ReplayPool,
    /// Adam learning rate (1e-4).
    pub lr: f64,
    /// Adam β1.
    pub beta1: f64,
    /// Adam β2 (paper 0.99, authors' code 0.999).
    pub beta2: f64,
    /// γ of the regulariser (1e-2).
    pub gamma: f64,
    /// Cap on D_t in the regulariser's weight γ·D_t (0 = none, the paper's form). With the
    /// tracker on online losses D_t reaches 40–250 at the biggest changes (issue 18's note).
    #[serde(default)]
    pub reg_dt_cap: f64,
    /// `"adam"` (default, the paper's: the penalty's gradient goes through Adam with the loss's)
    /// or `"decoupled"` (Adam on the loss alone, then the penalty's own step, AdamW-style).
    #[serde(default = "default_reg_update")]
    pub reg_update: RegUpdate,
    /// The D_t that weighs the penalty on a replay step: `"sample"` (default: the replayed
    /// batch's own) or `"stream"` (the last online step's).
    #[serde(default = "default_replay_step_dt")]
    pub replay_step_dt: ReplayStepDt,
    /// α_L of the loss tracker (0.1).
    pub tracker_alpha: f64,
    /// Tracker variance update with the old mean (authors' code) instead of the new one.
    pub tracker_old_mean: bool,
    /// Update the tracker on replay steps too (the authors' code); false (default) = online steps
    /// only, as the paper models the loss of the incoming sample (METHOD.md §3.1).
    pub tracker_on_replay: bool,
    /// The tracker's initial statistics: `"calibrate"` (default: the online loss of the
    /// pre-trained network over held pre-training frames, see `train::calibrate`), `"pretrain"`
    /// (pre-training's running batch-loss statistics) or `[mu, var]`.
    #[serde(default)]
    pub tracker_init: TrackerInit,
    /// Replay memory budget in bytes (paper 1.5 GB).
    pub memory_bytes: u64,
    /// Replay memory budget in frames (0 = bytes only).
    pub memory_frames: usize,
    /// Stored frame codec: `png` or `jpeg`.
    pub codec: FrameCodec,
    /// JPEG quality when `codec = "jpeg"`.
    pub jpeg_quality: u8,
    /// Also checkpoint every this many steps (0 = at domain changes and the end only).
    pub checkpoint_every: usize,
    /// Relative jitter ε of the pre-trained weights at a fresh online start: every trainable
    /// parameter θ becomes θ·(1 + ε·z), z ~ N(0, 1) from a generator of `seed` (0 = off, the
    /// paper's protocol). It gives FT and Reg. a seed: they draw nothing at random online, yet
    /// their end state is chaotic (a penalty of γ = 1e-8 moved the demo's SfM FT NDP AbsRel from
    /// 0.439 to 0.451), so one run says little about their spread; with ε > 0 experiments run
    /// them with every seed like the others.
    #[serde(default)]
    pub weight_jitter: f64,
    /// Batch normalisation during online steps: `"train"` (default, the paper's protocol: batch
    /// statistics of the one-frame batch, running statistics updated) or `"frozen"` (the
    /// pre-trained running statistics, never updated; γ and β still learn). The tracker's
    /// calibration measures the loss the same way.
    #[serde(default = "default_online_batch_norm")]
    pub batch_norm: OnlineBatchNorm,
}

/// Evaluation protocol (METHOD.md §5).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Minimum valid depth, metres.
    pub min_depth: f64,
    /// Maximum valid depth outdoors, metres.
    pub max_depth_outdoor: f64,
    /// Maximum valid depth indoors, metres.
    pub max_depth_indoor: f64,
    /// `garg` (Garg/Eigen crop for outdoor data) or `none`.
    pub crop: Crop,
    /// Clamp predictions to [min_depth, max_depth].
    pub clamp: bool,
    /// Evaluate the left camera instead of the right one: its disparity is predicted on the left
    /// grid (the network run on the mirrored, swapped pair) and scored against the left camera's
    /// ground truth. Both sides are then the same camera; this is not the authors' scoring of the
    /// right-grid prediction against left ground truth, which coudepth does not offer.
    pub stereo_left_gt: bool,
}

/// Where and how to run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// `cpu` or `cuda:N`.
    pub device: String,
    /// CPU threads for libtorch (0 = all cores).
    pub threads: usize,
    /// When other processes keep cores busy: `fewer-threads` (default: the training loops use
    /// only the free cores, [`crate::device::ThreadGovernor`]) or `keep`.
    #[serde(default = "default_contention")]
    pub under_contention: Contention,
}

fn default_replay_step_dt() -> ReplayStepDt {
    ReplayStepDt::Sample
}

fn default_online_batch_norm() -> OnlineBatchNorm {
    OnlineBatchNorm::Train
}

fn default_reg_update() -> RegUpdate {
    RegUpdate::Adam
}

fn default_contention() -> Contention {
    Contention::FewerThreads
}

impl Config {
    /// The seed of the networks' initial weights: `pretrain.init_seed`, else `seed`.
    pub fn init_seed(&self) -> u64 {
        self.pretrain.init_seed.unwrap_or(self.seed)
    }

    /// The paper's setting: 256×320, ResNet18 + monodepth2 decoder.
    pub fn paper() -> Config {
        Config {
            preset: "paper".into(),
            seed: 0,
            mode: Mode::Stereo,
            data: DataConfig {
                dataset: Dataset::Synthetic,
                height: 256,
                width: 320,
                frames_per_sequence: 200,
                pretrain_sequences: 10,
                online_sequences: 5,
                test_sequences: 4,
                test_stride: 10,
                frame_gap: 1,
                frame_gap_indoor: 1,
                camera_shake: 0.0,
                texture: Texture::Rich,
                motion: Motion::Steady,
                indoor_pairs: IndoorPairs::Video,
                online_group: Group::Outdoor,
                other_group: Group::Indoor,
                pretrain_groups: PretrainGroups::Both,
                kitti_root: None,
                kitti_eigen_list: None,
                kitti_gt: None,
                kitti_sfm_root: None,
                kitti_categories: None,
                vkitti_root: None,
                nyu_root: None,
                max_frames_per_sequence: 0,
                online_order: Vec::new(),
            },
            model: ModelConfig {
                network: Network::Resnet18,
                hrnet: HrnetConfig::default(),
                encoder_channels: vec![64, 64, 128, 256, 512],
                encoder_blocks: vec![2, 2, 2, 2],
                decoder_channels: vec![16, 32, 64, 128, 256],
                unused_heads: false,
                precision: Precision::Auto,
                stereo_max_disp: 0.3,
                stereo_input: StereoInput::Concat,
                stereo_init_disp: None,
                imagenet_weights: None,
                pose_head_channels: 256,
                learn_intrinsics: true,
                learn_pose: true,
                intrinsics_scale: 1.0,
                intrinsics_model: IntrinsicsModel::Pair,
                focal_init: None,
                pose_translation_scale: 0.01,
                sfm_scale: SfmScale::Free,
                reverse_pose: ReversePose::Network,
            },
            loss: LossConfig {
                l1_weight: 0.15,
                ssim_weight: 0.85,
                smooth_weight: 0.1,
                stereo_smooth_edges: SmoothEdges::Left,
                sfm_smooth_pretrain: 0.001,
                sfm_smooth_online: 0.1,
                sfm_smooth_on_depth: false,
                sfm_auto_mask: true,
                sfm_geometry: true,
                sfm_geometry_warmup: 0,
                multi_scale: false,
                stereo_occlusion_mask: false,
            },
            pretrain: PretrainConfig {
                epochs: 20,
                batch_size: 4,
                lr: 1e-4,
                beta1: 0.9,
                beta2: 0.999,
                checkpoint_every: 0,
                lr_schedule: LrSchedule::Constant,
                flip_probability: 0.0,
                colour_jitter_probability: 0.0,
                init_seed: None,
            },
            online: OnlineConfig {
                method: Method::Prop,
                seed: 0,
                mixing: Mixing::Coin,
                replay_probability: 0.5,
                replay_k: 1,
                replay_pool: ReplayPool::Balanced,
                lr: 1e-4,
                beta1: 0.9,
                beta2: 0.99,
                gamma: 1e-2,
                reg_dt_cap: 0.0,
                reg_update: RegUpdate::Adam,
                replay_step_dt: ReplayStepDt::Sample,
                tracker_alpha: 0.1,
                tracker_old_mean: false,
                tracker_on_replay: false,
                tracker_init: TrackerInit::From(TrackerSource::Calibrate),
                memory_bytes: 1_500_000_000,
                memory_frames: 0,
                codec: FrameCodec::Png,
                jpeg_quality: 90,
                checkpoint_every: 0,
                weight_jitter: 0.0,
                batch_norm: OnlineBatchNorm::Train,
            },
            eval: EvalConfig {
                min_depth: 1e-3,
                max_depth_outdoor: 80.0,
                max_depth_indoor: 10.0,
                crop: Crop::Garg,
                clamp: true,
                stereo_left_gt: false,
            },
            runtime: RuntimeConfig { device: "cpu".into(), threads: 0, under_contention: Contention::FewerThreads },
            stream: StreamConfig::default(),
        }
    }

    /// A small setting for tests and the demo: 64×96 frames and a narrow network.
    pub fn tiny() -> Config {
        let mut c = Config::paper();
        c.preset = "tiny".into();
        c.data.height = 64;
        c.data.width = 96;
        c.data.frames_per_sequence = 40;
        c.data.pretrain_sequences = 3;
        c.data.online_sequences = 1;
        c.data.test_sequences = 2;
        c.data.test_stride = 8;
        // At 96 px wide, consecutive driving frames move ~13× fewer pixels than KITTI's at
        // 1242 px: pair every third frame outdoors (indoor hand-held motion is large enough).
        c.data.frame_gap = 3;
        c.model.encoder_channels = vec![16, 16, 32, 64, 128];
        c.model.encoder_blocks = vec![1, 1, 1, 1];
        c.model.decoder_channels = vec![8, 16, 16, 32, 64];
        c.model.pose_head_channels = 64;
        // DiffNet narrowed like the ResNet (about a quarter of the channels, one module a stage).
        c.model.hrnet = HrnetConfig { width: 8, stem: 16, blocks: 1, modules: vec![1, 1, 1] };
        c.pretrain.epochs = 6;
        c.pretrain.batch_size = 4;
        c.pretrain.lr = 5e-4;
        c
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Config> {
        match name {
            "paper" => Ok(Config::paper()),
            "tiny" => Ok(Config::tiny()),
            _ => Err(Error::Unknown { what: "preset", name: name.into(), known: "paper, tiny".into() }),
        }
    }

    /// Loads a TOML file; keys it omits keep the values of the preset it names (or `tiny`).
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let value: toml::Value = toml::from_str(&text).map_err(|e| Error::config(path.display().to_string(), e.to_string()))?;
        if value.as_table().is_none_or(|t| t.is_empty()) {
            // An empty file (a run folder whose save was cut short, a `touch`) is not "the tiny
            // preset": say so instead of silently training with other settings.
            return Err(Error::config(path.display().to_string(), "the config file is empty"));
        }
        let preset = value.get("preset").and_then(|v| v.as_str()).unwrap_or("tiny");
        let base = Config::preset(preset)?;
        let mut tree = toml::Value::try_from(&base).map_err(|e| Error::config("preset", e.to_string()))?;
        let mut added = Vec::new();
        merge(&mut tree, &value, "", &mut added)?;
        tree.try_into().map_err(|e: toml::de::Error| {
            let msg = e.to_string();
            // A key merge added (absent from the preset) that no field takes: name it by path.
            match added.iter().find(|k| msg.contains(&format!("unknown field `{}`", k.rsplit('.').next().unwrap_or(k)))) {
                Some(k) => Error::config(k, format!("unknown key in {}", path.display())),
                None => Error::config(path.display().to_string(), msg),
            }
        })
    }

    /// Applies a dotted override `a.b.c=value` (value parsed as TOML; bare words as strings).
    pub fn set(&mut self, assignment: &str) -> Result<()> {
        let (key, raw) =
            assignment.split_once('=').ok_or_else(|| Error::config(assignment, "expected KEY=VALUE (e.g. pretrain.lr=1e-4)"))?;
        let key = key.trim();
        let raw = raw.trim();
        let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
            Ok(t) => t.get("v").cloned().unwrap_or(toml::Value::String(raw.into())),
            Err(_) => toml::Value::String(raw.into()),
        };
        let mut tree = toml::Value::try_from(&*self).map_err(|e| Error::config(key, e.to_string()))?;
        let parts: Vec<&str> = key.split('.').collect();
        let mut node = &mut tree;
        // A value of another TOML type than the current one is refused unless the field takes
        // several (`online.tracker_init`: a name or `[mu, var]`), which deserialising tells.
        let mut other_type = None;
        let mut unknown_leaf = None;
        for (i, p) in parts.iter().enumerate() {
            let table = node.as_table_mut().ok_or_else(|| Error::config(key, "is not a table"))?;
            if !table.contains_key(*p) {
                let known: Vec<String> = table.keys().cloned().collect();
                let unknown = Error::config(key, format!("unknown key '{p}' (known here: {})", known.join(", ")));
                // An optional field left unset is absent from the tree: a leaf may be added,
                // and deserialising (unknown fields denied) tells whether the field exists.
                if i + 1 == parts.len() && !value.is_table() {
                    table.insert((*p).to_string(), value.clone());
                    unknown_leaf = Some(unknown);
                    break;
                }
                return Err(unknown);
            }
            let Some(child) = table.get_mut(*p) else {
                break;
            };
            if i + 1 == parts.len() {
                // Integers may be given where floats are expected.
                let v = match (&*child, &value) {
                    (toml::Value::Float(_), toml::Value::Integer(n)) => toml::Value::Float(*n as f64),
                    _ => value.clone(),
                };
                if std::mem::discriminant(&*child) != std::mem::discriminant(&v) {
                    other_type = Some(format!("expected a {}, got '{raw}'", child.type_str()));
                }
                *child = v;
                break;
            }
            node = child;
        }
        let cfg: Config = tree.try_into().map_err(|e: toml::de::Error| match unknown_leaf {
            Some(unknown) if e.to_string().contains("unknown field") => unknown,
            _ => Error::config(key, other_type.unwrap_or_else(|| e.to_string())),
        })?;
        cfg.validate()?;
        *self = cfg;
        Ok(())
    }

    /// Checks values that serde cannot: resolution multiple of 32, positive sizes, known names.
    pub fn validate(&self) -> Result<()> {
        let d = &self.data;
        let min = MIN_INPUT_SIDE;
        if d.height < min || d.width < min || d.height % 32 != 0 || d.width % 32 != 0 {
            return Err(Error::config(
                "data.height/data.width",
                format!("{}x{} must be multiples of 32, at least {min}", d.height, d.width),
            ));
        }
        if self.model.encoder_channels.len() != 5 || self.model.encoder_channels.iter().any(|&c| c <= 0) {
            return Err(Error::config("model.encoder_channels", "needs 5 positive channel counts"));
        }
        if self.model.decoder_channels.len() != 5 || self.model.decoder_channels.iter().any(|&c| c <= 0) {
            return Err(Error::config("model.decoder_channels", "needs 5 positive channel counts"));
        }
        if self.model.encoder_blocks.len() != 4 || self.model.encoder_blocks.contains(&0) {
            return Err(Error::config("model.encoder_blocks", "needs 4 positive block counts"));
        }
        if self.model.network == Network::Diffnet {
            let h = &self.model.hrnet;
            if h.width <= 0 || h.stem <= 0 || h.blocks == 0 || h.modules.len() != 3 || h.modules.contains(&0) {
                return Err(Error::config("model.hrnet", "needs positive width, stem, blocks and 3 positive module counts"));
            }
            if self.model.imagenet_weights.is_some() {
                return Err(Error::config("model.imagenet_weights", "ImageNet weights are for the resnet18 network only"));
            }
        }
        if !(0.0..=0.5).contains(&self.data.camera_shake) {
            return Err(Error::config("data.camera_shake", "must be between 0 and 0.5 radians"));
        }
        if !(self.model.pose_translation_scale > 0.0 && self.model.pose_translation_scale.is_finite()) {
            return Err(Error::config("model.pose_translation_scale", "must be a positive number"));
        }
        if self.model.sfm_scale == SfmScale::PairMean && !self.model.learn_pose {
            return Err(Error::config(
                "model.sfm_scale",
                "\"pair-mean\" fixes the depth's scale, which known (metric) poses already set: use it with model.learn_pose = true",
            ));
        }
        if !(self.model.intrinsics_scale > 0.0 && self.model.intrinsics_scale.is_finite()) {
            return Err(Error::config("model.intrinsics_scale", "must be a positive number"));
        }
        if let Some(f) = self.model.focal_init
            && !f.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= 10.0)
        {
            return Err(Error::config("model.focal_init", "needs two focal lengths [fx/W, fy/H], each positive and at most 10"));
        }
        if self.pretrain.batch_size == 0 {
            return Err(Error::config("pretrain.batch_size", "must be at least 1"));
        }
        if self.loss.multi_scale && self.model.network != Network::Resnet18 {
            return Err(Error::config("loss.multi_scale", "is built for the resnet18 network's decoder only"));
        }
        for (k, p) in [
            ("pretrain.flip_probability", self.pretrain.flip_probability),
            ("pretrain.colour_jitter_probability", self.pretrain.colour_jitter_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(Error::config(k, format!("must be in [0, 1], got {p}")));
            }
        }
        let o = &self.online;
        for (k, v) in [("pretrain.lr", self.pretrain.lr), ("online.lr", o.lr)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::config(k, format!("must be a positive finite number, got {v}")));
            }
        }
        for (k, b) in [
            ("pretrain.beta1", self.pretrain.beta1),
            ("pretrain.beta2", self.pretrain.beta2),
            ("online.beta1", o.beta1),
            ("online.beta2", o.beta2),
        ] {
            if !(0.0..1.0).contains(&b) {
                return Err(Error::config(k, format!("must be in [0, 1), got {b}")));
            }
        }
        if !(o.reg_dt_cap >= 0.0 && o.reg_dt_cap.is_finite()) {
            return Err(Error::config("online.reg_dt_cap", format!("must be a finite number ≥ 0 (0 = no cap), got {}", o.reg_dt_cap)));
        }
        if !(o.weight_jitter >= 0.0 && o.weight_jitter < 1.0) {
            return Err(Error::config(
                "online.weight_jitter",
                format!("must be in [0, 1) (a relative perturbation), got {}", o.weight_jitter),
            ));
        }
        if !(o.gamma >= 0.0 && o.gamma.is_finite()) {
            return Err(Error::config("online.gamma", format!("must be a finite number ≥ 0, got {}", o.gamma)));
        }
        if !(o.tracker_alpha > 0.0 && o.tracker_alpha <= 1.0) {
            return Err(Error::config("online.tracker_alpha", format!("must be in (0, 1], got {}", o.tracker_alpha)));
        }
        if let TrackerInit::Fixed([m, v]) = o.tracker_init
            && !(m.is_finite() && v.is_finite() && v > 0.0)
        {
            return Err(Error::config("online.tracker_init", format!("[mu, var] must be finite with var > 0, got [{m}, {v}]")));
        }
        if !(1..=100).contains(&o.jpeg_quality) {
            return Err(Error::config("online.jpeg_quality", format!("must be in 1..=100, got {}", o.jpeg_quality)));
        }
        if o.memory_bytes == 0 {
            return Err(Error::config("online.memory_bytes", "must be at least 1 byte"));
        }
        let s = &self.stream;
        for (k, v) in [("stream.guard_sigma", s.guard_sigma), ("stream.guard_cap", s.guard_cap)] {
            if !v.is_finite() {
                return Err(Error::config(k, format!("must be a finite number, got {v}")));
            }
        }
        let e = &self.eval;
        if !(e.min_depth > 0.0
            && e.min_depth < e.max_depth_indoor.min(e.max_depth_outdoor)
            && e.max_depth_outdoor.is_finite()
            && e.max_depth_indoor.is_finite())
        {
            return Err(Error::config("eval.min_depth/max_depth_*", "need 0 < min_depth < max_depth_indoor, max_depth_outdoor (finite)"));
        }
        if let Some(d) = self.model.stereo_init_disp
            && !(d > 0.0 && d < self.model.stereo_max_disp)
        {
            return Err(Error::config(
                "model.stereo_init_disp",
                format!("must lie strictly between 0 and model.stereo_max_disp ({}), got {d}", self.model.stereo_max_disp),
            ));
        }
        if !(self.model.stereo_max_disp > 0.0 && self.model.stereo_max_disp <= 1.0) {
            return Err(Error::config("model.stereo_max_disp", format!("must be in (0, 1], got {}", self.model.stereo_max_disp)));
        }
        for (k, v) in [
            ("loss.l1_weight", self.loss.l1_weight),
            ("loss.ssim_weight", self.loss.ssim_weight),
            ("loss.smooth_weight", self.loss.smooth_weight),
            ("loss.sfm_smooth_pretrain", self.loss.sfm_smooth_pretrain),
            ("loss.sfm_smooth_online", self.loss.sfm_smooth_online),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::config(k, format!("must be a finite number ≥ 0, got {v}")));
            }
        }
        if self.runtime.threads > MAX_THREADS {
            return Err(Error::config(
                "runtime.threads",
                format!("{} threads: at most {MAX_THREADS} (0 = all cores)", self.runtime.threads),
            ));
        }
        if self.stream.queue == 0 {
            return Err(Error::config("stream.queue", "must be at least 1"));
        }
        if !(self.stream.fps >= 0.0) || !self.stream.fps.is_finite() {
            return Err(Error::config("stream.fps", "must be a finite number ≥ 0"));
        }
        if !(0.0..=1.0).contains(&self.online.replay_probability) {
            return Err(Error::config("online.replay_probability", "must be in [0, 1]"));
        }
        let gap = self.data.frame_gap.max(self.data.frame_gap_indoor);
        if self.data.test_stride == 0 || self.data.frame_gap == 0 || self.data.frame_gap_indoor == 0 || self.data.frames_per_sequence <= gap
        {
            return Err(Error::config("data", "test_stride and frame_gap must be ≥ 1 and frames_per_sequence > frame_gap"));
        }
        Ok(())
    }

    /// The resolved config as TOML text.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::config("config", e.to_string()))
    }

    /// Writes the resolved config to `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.to_toml()?).map_err(|e| Error::io(path, e))
    }
}

/// Writes `over` into `base` key by key. A leaf key the base lacks (an optional field left unset,
/// or a typo) is added and its dotted path pushed to `added`, for deserialising to decide.
fn merge(base: &mut toml::Value, over: &toml::Value, prefix: &str, added: &mut Vec<String>) -> Result<()> {
    let (Some(b), Some(o)) = (base.as_table_mut(), over.as_table()) else {
        *base = over.clone();
        return Ok(());
    };
    for (k, v) in o {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match b.get_mut(k) {
            // An optional field left unset is absent from the preset's tree; whether the
            // field exists is checked where the merged tree is deserialised.
            None if !v.is_table() => {
                b.insert(k.clone(), v.clone());
                added.push(key);
            }
            None => {
                let known: Vec<String> = b.keys().cloned().collect();
                return Err(Error::config(&key, format!("unknown key (known here: {})", known.join(", "))));
            }
            Some(slot) if slot.is_table() => merge(slot, v, &key, added)?,
            Some(slot) => {
                *slot = match (&*slot, v) {
                    (toml::Value::Float(_), toml::Value::Integer(n)) => toml::Value::Float(*n as f64),
                    _ => v.clone(),
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn augmentation_probabilities_outside_zero_to_one_are_refused_by_name() {
        for (key, set) in [
            ("pretrain.flip_probability", (|c: &mut Config, p| c.pretrain.flip_probability = p) as fn(&mut Config, f64)),
            ("pretrain.colour_jitter_probability", |c: &mut Config, p| c.pretrain.colour_jitter_probability = p),
        ] {
            for p in [0.0, 0.5, 1.0] {
                let mut c = Config::tiny();
                set(&mut c, p);
                assert!(c.validate().is_ok(), "{key} = {p}");
            }
            for p in [-0.1, 1.5, f64::NAN] {
                let mut c = Config::tiny();
                set(&mut c, p);
                let e = c.validate().unwrap_err().to_string();
                assert!(e.contains(key), "{key} = {p}: {e}");
            }
        }
        // Absent from an older config file: off.
        let mut text = toml::to_string(&Config::tiny()).unwrap();
        text = text.lines().filter(|l| !l.starts_with("colour_jitter_probability")).collect::<Vec<_>>().join("\n");
        let back: Config = toml::from_str(&text).unwrap();
        assert_eq!(back.pretrain.colour_jitter_probability, 0.0);
    }

    #[test]
    fn the_initial_weights_follow_init_seed_else_the_seed() {
        let mut c = Config::tiny();
        c.seed = 7;
        assert_eq!(c.init_seed(), 7);
        let text = toml::to_string(&c).unwrap();
        assert!(!text.contains("init_seed"), "unset stays out of the file");
        c.pretrain.init_seed = Some(11);
        assert_eq!(c.init_seed(), 11);
        assert_eq!(c.seed, 7);
        let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.init_seed(), 11);
    }

    #[test]
    fn presets_validate_and_round_trip() {
        for c in [Config::paper(), Config::tiny()] {
            c.validate().unwrap();
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("c.toml");
            c.save(&p).unwrap();
            assert_eq!(Config::load(&p).unwrap(), c);
        }
    }

    #[test]
    fn overrides_and_their_errors_name_the_key() {
        let mut c = Config::tiny();
        c.set("pretrain.lr=1e-3").unwrap();
        assert_eq!(c.pretrain.lr, 1e-3);
        c.set("pretrain.lr=1").unwrap();
        assert_eq!(c.pretrain.lr, 1.0);
        c.set("eval.crop=none").unwrap();
        assert_eq!(c.eval.crop, Crop::None);
        c.set("mode=sfm").unwrap();
        assert_eq!(c.mode, Mode::Sfm);
        let e = c.set("pretrain.lrr=1").unwrap_err().to_string();
        assert!(e.contains("pretrain.lrr") && e.contains("unknown"), "{e}");
        let e = c.set("data.height=50").unwrap_err().to_string();
        assert!(e.contains("data.height"), "{e}");
        let e = c.set("pretrain.epochs=many").unwrap_err().to_string();
        assert!(e.contains("pretrain.epochs"), "{e}");
        let e = c.set("mode=mono").unwrap_err().to_string();
        assert!(e.contains("mode"), "{e}");
        // Choice fields and paths are typed; errors still name the key and the known names.
        c.set("stream.policy=infer-only").unwrap();
        assert_eq!(c.stream.policy, Policy::InferOnly);
        let e = c.set("online.method=best").unwrap_err().to_string();
        assert!(e.contains("online.method") && e.contains("prop"), "{e}");
        let e = c.set("data.online_group=city").unwrap_err().to_string();
        assert!(e.contains("data.online_group") && e.contains("weather"), "{e}");
        assert_eq!(c.data.kitti_root, None);
        c.set("data.kitti_root=/data/kitti").unwrap();
        assert_eq!(c.data.kitti_root.as_deref(), Some(Path::new("/data/kitti")));
        c.set("data.kitti_root=''").unwrap();
        assert_eq!(c.data.kitti_root, None);
    }

    #[test]
    fn the_tracker_init_is_a_source_name_or_two_numbers() {
        let mut c = Config::tiny();
        assert_eq!(c.online.tracker_init, TrackerInit::From(TrackerSource::Calibrate));
        assert!(!c.online.tracker_on_replay, "the tracker models the incoming sample's loss by default");
        c.set("online.tracker_init=[0.7, 0.7]").unwrap();
        assert_eq!(c.online.tracker_init, TrackerInit::Fixed([0.7, 0.7]));
        c.set("online.tracker_init=pretrain").unwrap();
        assert_eq!(c.online.tracker_init, TrackerInit::From(TrackerSource::Pretrain));
        c.set("online.tracker_init=[0.25, 1e-3]").unwrap();
        assert_eq!(c.online.tracker_init, TrackerInit::Fixed([0.25, 1e-3]));
        c.set("online.tracker_init=calibrate").unwrap();
        // A TOML round trip (a run folder's config.toml) keeps each form.
        for v in [TrackerInit::Fixed([0.7, 0.7]), TrackerInit::From(TrackerSource::Pretrain)] {
            let mut d = Config::tiny();
            d.online.tracker_init = v;
            let back: Config = toml::from_str(&toml::to_string(&d).unwrap()).unwrap();
            assert_eq!(back.online.tracker_init, v);
        }
        for bad in
            ["online.tracker_init=guess", "online.tracker_init=[0.7]", "online.tracker_init=[0.7, -1]", "online.tracker_init=[0.7, nan]"]
        {
            let e = c.set(bad).expect_err(bad).to_string();
            assert!(e.contains("online.tracker_init"), "{bad}: {e}");
        }
        assert_eq!(c, Config::tiny(), "refused overrides changed the config");
        // An integer where a number of another type is expected is still refused plainly.
        let e = c.set("online.method=3").unwrap_err().to_string();
        assert!(e.contains("online.method"), "{e}");
    }

    #[test]
    fn non_finite_and_out_of_range_settings_are_refused_naming_the_key() {
        for (set, key) in [
            ("online.lr=nan", "online.lr"),
            ("online.lr=-1e-4", "online.lr"),
            ("online.lr=inf", "online.lr"),
            ("pretrain.lr=inf", "pretrain.lr"),
            ("online.gamma=inf", "online.gamma"),
            ("online.gamma=-1", "online.gamma"),
            ("online.reg_dt_cap=-1", "online.reg_dt_cap"),
            ("online.reg_dt_cap=inf", "online.reg_dt_cap"),
            ("online.reg_update=sgd", "online.reg_update"),
            ("online.replay_step_dt=batch", "online.replay_step_dt"),
            ("runtime.under_contention=ignore", "runtime.under_contention"),
            ("stream.learner_priority=high", "stream.learner_priority"),
            ("model.precision=fp16", "model.precision"),
            ("online.beta2=1", "online.beta2"),
            ("online.tracker_alpha=0", "online.tracker_alpha"),
            ("online.jpeg_quality=0", "online.jpeg_quality"),
            ("stream.guard_sigma=nan", "stream.guard_sigma"),
            ("eval.min_depth=0", "eval.min_depth"),
            ("loss.ssim_weight=nan", "loss.ssim_weight"),
            ("runtime.threads=100000", "runtime.threads"),
        ] {
            let mut c = Config::tiny();
            let e = c.set(set).expect_err(set).to_string();
            assert!(e.contains(key), "{set}: {e}");
            assert_eq!(c, Config::tiny(), "{set}: a refused override changed the config");
        }
        let mut c = Config::tiny();
        c.set("runtime.threads=16").unwrap();
        // 32 pixels is a multiple of 32 but below what the networks can take.
        let e = c.set("data.height=32").unwrap_err().to_string();
        assert!(e.contains("data.height") && e.contains("at least 64"), "{e}");
    }

    #[test]
    fn an_empty_config_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("config.toml");
        for text in ["", "\n# nothing\n"] {
            std::fs::write(&p, text).unwrap();
            let e = Config::load(&p).unwrap_err().to_string();
            assert!(e.contains("config.toml") && e.contains("empty"), "{e}");
        }
    }

    #[test]
    fn unknown_keys_in_files_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "preset = \"tiny\"\n[pretrain]\nepochz = 3\n").unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("pretrain.epochz"), "{e}");
        std::fs::write(&p, "preset = \"tiny\"\n[pretrain]\nepochs = 3\n").unwrap();
        assert_eq!(Config::load(&p).unwrap().pretrain.epochs, 3);
    }

    #[test]
    fn optional_fields_left_unset_by_the_preset_can_be_set_in_files_and_with_set() {
        // Unset options are absent from the preset's tree, so they are added, not replaced.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "preset = \"tiny\"\n[model]\nfocal_init = [0.87, 1.3]\nstereo_init_disp = 0.05\n").unwrap();
        let c = Config::load(&p).unwrap();
        assert_eq!((c.model.focal_init, c.model.stereo_init_disp), (Some([0.87, 1.3]), Some(0.05)));
        let mut c = Config::tiny();
        c.set("model.focal_init=[0.6, 1.9]").unwrap();
        assert_eq!(c.model.focal_init, Some([0.6, 1.9]));
        // A run folder's saved config reads back with the option.
        std::fs::write(&p, toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(Config::load(&p).unwrap(), c);
        // A typo is still refused by its path, in a file and with --set; a bad value by its key.
        std::fs::write(&p, "preset = \"tiny\"\n[model]\nfocal_inti = [1.0, 1.0]\n").unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("model.focal_inti") && e.contains("unknown key"), "{e}");
        let e = Config::tiny().set("model.focal_inti=[1.0, 1.0]").unwrap_err().to_string();
        assert!(e.contains("model.focal_inti") && e.contains("unknown key"), "{e}");
        let e = Config::tiny().set("model.focal_init=[0.0, 1.0]").unwrap_err().to_string();
        assert!(e.contains("model.focal_init"), "{e}");
    }
}
