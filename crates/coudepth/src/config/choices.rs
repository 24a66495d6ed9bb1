//! The configuration's choice fields as types: each is written in TOML and on the command line by
//! its lower-case name (the names the string fields had, so older run folders still load), parsed
//! once by serde, and compared as a value everywhere else.

/// Declares a unit enum whose values have one name each in configs and on the command line, with
/// `ALL`, `name`, `parse` (the error lists the known names), `Display` and `FromStr`; with the
/// `clap` feature it is also a `clap::ValueEnum` under the same names.
macro_rules! choice {
    ($(#[$meta:meta])* $ty:ident, $what:literal { $($(#[$vmeta:meta])* $var:ident = $name:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
        #[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
        pub enum $ty {
            $($(#[$vmeta])* #[serde(rename = $name)] #[cfg_attr(feature = "clap", value(name = $name))] $var),+
        }

        impl $ty {
            /// Every value, in declaration order.
            pub const ALL: &'static [$ty] = &[$($ty::$var),+];

            /// The name written in configs, file names and on the command line.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$var => $name),+
                }
            }

            /// Parses a name (ASCII case ignored); the error lists the known names.
            pub fn parse(s: &str) -> crate::error::Result<$ty> {
                $ty::ALL.iter().copied().find(|v| v.name().eq_ignore_ascii_case(s)).ok_or_else(|| crate::error::Error::Unknown {
                    what: $what,
                    name: s.into(),
                    known: $ty::ALL.iter().map(|v| v.name()).collect::<Vec<_>>().join(", "),
                })
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = crate::error::Error;
            fn from_str(s: &str) -> crate::error::Result<$ty> {
                $ty::parse(s)
            }
        }
    };
}
pub(crate) use choice;

choice!(
    /// Which half of the method: stereo pairs or structure-from-motion on monocular video.
    Mode, "mode" {
        /// Rectified stereo pairs.
        Stereo = "stereo",
        /// Monocular video (structure from motion).
        Sfm = "sfm",
    }
);

choice!(
    /// A dataset group: a family of domains pre-trained on together and measured together.
    Group, "group" {
        /// Outdoor driving (KITTI-like; KITTI raw with `data.dataset = "real"`).
        Outdoor = "outdoor",
        /// Indoor hand-held (NYU-like; NYU v2).
        Indoor = "indoor",
        /// Outdoor with appearance variations (virtual-KITTI-like; virtual KITTI 2).
        Weather = "weather",
    }
);

impl Group {
    /// Whether depths are capped at the indoor maximum.
    pub fn indoor(self) -> bool {
        self == Group::Indoor
    }
}

choice!(
    /// A continual-learning method (METHOD.md §3.4); what each does lives in `continual`.
    Method, "method" {
        /// Fine-tuning: every online frame once, plain Adam.
        Ft = "ft",
        /// CoMoDA as the paper re-implements it: replay of the pre-training set only, coin flip.
        Comoda = "comoda",
        /// Regulariser only (ablation).
        Reg = "reg",
        /// Replay only (ablation).
        Rep = "rep",
        /// The proposed method: replay + regulariser.
        Prop = "prop",
    }
);

choice!(
    /// Where the groups' frames come from (`data.dataset`).
    Dataset, "dataset" {
        /// The embedded procedural world.
        Synthetic = "synthetic",
        /// KITTI / NYU / virtual KITTI 2 read from `data.kitti_root`, `nyu_root`, `vkitti_root`.
        Real = "real",
    }
);

choice!(
    /// The depth and pose networks (`model.network`).
    Network, "network" {
        /// ResNet18 encoder + monodepth2 decoder (the proposed network).
        Resnet18 = "resnet18",
        /// HRNet encoder + DiffNet decoder, pose network with CBAM blocks (METHOD.md §1.3).
        Diffnet = "diffnet",
    }
);

choice!(
    /// Arithmetic of the convolutions (`model.precision`).
    Precision, "precision" {
        /// What is fastest on the device the networks are built on
        /// ([`crate::device::resolve_precision`]): bf16 on a CPU with native bf16 (AMX or
        /// AVX512-BF16) at images of [`crate::device::AUTO_BF16_MIN_PIXELS`] or more, fp32
        /// elsewhere (CPUs without native bf16, small images, CUDA).
        Auto = "auto",
        /// fp32 throughout.
        Fp32 = "fp32",
        /// Convolutions in bfloat16 with fp32 master weights (autocast-style). Refused on a CPU
        /// without native bf16, where libtorch emulates it (measured 18× slower than fp32).
        Bf16 = "bf16",
        /// `bf16` even where the CPU only emulates it: slow, for checking bf16 numerics on any
        /// machine (the tests do).
        Bf16Forced = "bf16-forced",
    }
);

choice!(
    /// How a replay step mixes stored and online samples (`online.mixing`).
    Mixing, "mixing" {
        /// A coin flip picks the online or a replay sample (the authors' code).
        Coin = "coin",
        /// The online sample plus `online.replay_k` replay samples in one batch.
        Batch = "batch",
    }
);

choice!(
    /// How replay draws from the pre-training set when it holds several groups (`online.replay_pool`).
    ReplayPool, "replay pool" {
        /// Each group equally often (the authors interleave their two datasets 50/50).
        Balanced = "balanced",
        /// Each group in proportion to its size (uniform over all pre-training samples).
        Proportional = "proportional",
    }
);

choice!(
    /// Which groups pre-training trains on (`data.pretrain_groups`).
    PretrainGroups, "pre-training groups" {
        /// The online and the other group, interleaved 50/50 (the paper's stereo and SfM tables).
        Both = "both",
        /// The other group only (the paper's KITTI-only pre-training before virtual KITTI online).
        Other = "other",
    }
);

choice!(
    /// Where the loss tracker's initial statistics come from when `online.tracker_init` names a
    /// source instead of giving `[mu, var]`.
    TrackerSource, "tracker init" {
        /// Measured on the online objective: the pre-trained network at batch 1 with the online
        /// loss weights over held pre-training frames of the online group (stored with the run).
        Calibrate = "calibrate",
        /// The running statistics of pre-training's batch losses (the authors' code).
        Pretrain = "pretrain",
    }
);

/// The loss tracker's initial (μ, σ²) for online learning (`online.tracker_init`): written
/// `"calibrate"`, `"pretrain"` or `[mu, var]` (e.g. `[0.7, 0.7]`, the paper's constants).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum TrackerInit {
    /// Statistics from a source.
    From(TrackerSource),
    /// Fixed statistics `[mu, var]` (loss units and loss units squared).
    Fixed([f64; 2]),
}

impl Default for TrackerInit {
    fn default() -> Self {
        TrackerInit::From(TrackerSource::Calibrate)
    }
}

impl std::fmt::Display for TrackerInit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrackerInit::From(s) => write!(f, "{s}"),
            TrackerInit::Fixed([m, v]) => write!(f, "[{m}, {v}]"),
        }
    }
}

choice!(
    /// Codec of frames stored in the replay memory (`online.codec`).
    FrameCodec, "codec" {
        /// Lossless PNG.
        Png = "png",
        /// JPEG at `online.jpeg_quality`.
        Jpeg = "jpeg",
    }
);

choice!(
    /// Evaluation crop of outdoor frames (`eval.crop`).
    Crop, "crop" {
        /// The Garg/Eigen crop.
        Garg = "garg",
        /// The whole frame.
        None = "none",
    }
);

choice!(
    /// Which image gives the stereo smoothness edge weights (`loss.stereo_smooth_edges`).
    SmoothEdges, "smoothness edges" {
        /// The left image (METHOD.md).
        Left = "left",
        /// The reconstructed view, on whose grid the disparity lives.
        Target = "target",
    }
);

choice!(
    /// Which D_t weighs the regulariser on a replay step (`online.replay_step_dt`).
    ReplayStepDt, "replay-step D_t" {
        /// The replayed batch's own D_t against the stream's tracker (the loss formula read
        /// literally; with the tracker on online losses, a replayed frame of another domain has
        /// a large D_t: 57 of the 59 steps with D_t > 50 in a demo Prop. run were replay steps).
        Sample = "sample",
        /// The last online step's D_t: the stream's novelty.
        Stream = "stream",
    }
);

choice!(
    /// What batch normalisation does during an online step (`online.batch_norm`).
    OnlineBatchNorm, "online batch normalisation" {
        /// Training mode: each step normalises with its own batch's statistics (one frame
        /// under coin-flip mixing) and moves the running statistics (METHOD.md §4, the paper's
        /// protocol).
        Train = "train",
        /// Frozen: the pre-trained running statistics normalise every step and are never
        /// updated; γ and β still learn (as BN is usually handled in test-time adaptation with
        /// batch 1).
        Frozen = "frozen",
    }
);

impl OnlineBatchNorm {
    /// Whether an online step's forward runs BN in training mode (its batch's statistics, the
    /// running statistics updated).
    pub fn batch_statistics(self) -> bool {
        self == OnlineBatchNorm::Train
    }
}

choice!(
    /// How the regulariser's gradient reaches the weights (`online.reg_update`).
    RegUpdate, "regulariser update" {
        /// The paper's form: `γ·D_t·L_reg` joins the loss, so its gradient goes through Adam's
        /// moments with the loss's.
        Adam = "adam",
        /// Decoupled from Adam, as AdamW decouples weight decay: Adam steps on the loss's
        /// gradient alone, then θ −= lr·γ·D_t·|θ|·sign(θ − θ_{t−1}). A penalty gradient that
        /// dwarfs the loss's can then no longer become a full-lr sign step on every weight, nor
        /// inflate Adam's second moment for the ~1/(1 − β2) steps after it.
        Decoupled = "decoupled",
    }
);

choice!(
    /// What a training loop does when other processes compete for the CPU cores
    /// (`runtime.under_contention`, [`crate::device::ThreadGovernor`]).
    Contention, "contention policy" {
        /// Use only the cores the other processes leave free (at least one thread), back to
        /// `runtime.threads` when they are gone. On an idle machine it never acts, so results stay
        /// bit-identical; under contention the thread count (and so the float summation order)
        /// follows the load.
        FewerThreads = "fewer-threads",
        /// Keep `runtime.threads` whatever the load (bit-identical results always; libgomp's
        /// spinning threads then wait for descheduled siblings, 4–9× slower steps measured).
        Keep = "keep",
    }
);

choice!(
    /// The real-time policy of `coudepth stream` (`stream.policy`).
    Policy, "stream policy" {
        /// Learn on every frame; the input waits.
        Every = "every",
        /// Infer every frame, learn on the newest, drop the rest.
        Latest = "latest",
        /// Inference only.
        InferOnly = "infer-only",
        /// Infer every frame on one thread from the latest published weights; learn on the
        /// newest frame on another, publishing every `stream.publish_every` steps.
        Async = "async",
    }
);

choice!(
    /// The scheduling priority of the async stream's learner thread against inference
    /// (`stream.learner_priority`, Linux; [`crate::device::lower_this_thread_priority`]).
    LearnerPriority, "learner priority" {
        /// `SCHED_IDLE`: the learner runs only on a core nothing else wants, so inference runs
        /// at the speed it has alone; while other processes keep every core busy the learner
        /// waits for them too (the stream warns after 30 s without a step).
        Idle = "idle",
        /// Nice 19: the learner yields to inference and keeps a small share of a busy core (on
        /// the EEVDF scheduler of Linux ≥ 6.6 it may finish its time slice before a woken
        /// inference thread runs, which slowed inference by about a third, measured; beside a
        /// busy process it starved as `idle` did).
        Low = "low",
        /// The priority inference has: the two share the cores.
        Equal = "equal",
    }
);

/// serde for `Option<PathBuf>` written as a string, `""` meaning none: configs of older run
/// folders wrote absent paths as `""`, and a key that is always present can be overridden with
/// `--set` like any other.
pub mod optional_path {
    use serde::{Deserialize, Deserializer, Serializer};
    use std::path::PathBuf;

    /// Writes the path, or `""` for none.
    pub fn serialize<S: Serializer>(p: &Option<PathBuf>, s: S) -> std::result::Result<S::Ok, S::Error> {
        match p {
            Some(p) => s.serialize_str(&p.to_string_lossy()),
            None => s.serialize_str(""),
        }
    }

    /// Reads a path; `""` is none.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<PathBuf>, D::Error> {
        let s = String::deserialize(d)?;
        Ok(if s.is_empty() { None } else { Some(PathBuf::from(s)) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::{Deserialize, Serialize};

    #[test]
    fn names_parse_back_and_unknown_names_list_the_known_ones() {
        for p in Policy::ALL {
            assert_eq!(Policy::parse(p.name()).unwrap(), *p);
        }
        assert_eq!(Policy::parse("infer-only").unwrap(), Policy::InferOnly);
        assert_eq!(Method::parse("PROP").unwrap(), Method::Prop);
        let e = Group::parse("city").unwrap_err().to_string();
        assert!(e.contains("city") && e.contains("outdoor, indoor, weather"), "{e}");
        // The TOML spelling is the name.
        #[derive(Serialize, Deserialize)]
        struct T {
            p: Policy,
            c: Crop,
        }
        let t: T = toml::from_str("p = \"infer-only\"\nc = \"none\"\n").unwrap();
        assert_eq!((t.p, t.c), (Policy::InferOnly, Crop::None));
        assert_eq!(toml::to_string(&t).unwrap(), "p = \"infer-only\"\nc = \"none\"\n");
    }
}

choice!(
    /// The pre-training learning-rate schedule (`pretrain.lr_schedule`).
    LrSchedule, "learning-rate schedule" {
        /// `pretrain.lr` throughout.
        Constant = "constant",
        /// `pretrain.lr`, then ×0.1 for the last quarter of the steps (monodepth2 divides by 10
        /// after 15 of its 20 epochs).
        Step = "step",
    }
);

choice!(
    /// How the synthetic world's surfaces are textured (`data.texture`).
    Texture, "synthetic texture" {
        /// Strong large-scale stains (wavelengths of metres, contrast up to ×13) and a grain at
        /// decimetres on every surface, the road's asphalt included, and texture kept at grazing
        /// angles: walls and roads give the matcher something to match near and far, as real
        /// ones do (the default since issue 17).
        Rich = "rich",
        /// The original world: weak stains (×0.7–1.3), plain asphalt, texture faded at grazing
        /// angles. The README's figures measured before issue 17 used it.
        Flat = "flat",
    }
);

choice!(
    /// How the synthetic camera moves (`data.motion`).
    Motion, "synthetic camera motion" {
        /// The world before issue 17's decision: outdoors near-pure forward translation (a
        /// 0.25 m sway in the lane, heading within 2°, pitch within 0.7°); indoors a walk
        /// with a slow pan. The default while the shipped weights were trained on it.
        Steady = "steady",
        /// Motion that rotates the way real footage does. Outdoors: lane changes (lateral
        /// amplitude up to 1.75 m, the heading follows the path, up to 17°), pitching ground
        /// (two bumps, 1.7 and 3.1 rad/s, about 1.7° together) and body roll (0.7°). Indoors: the walk
        /// with a faster pan added (±6° at 1.2 rad/s), tilt (±3.4° at 1.1 rad/s) and
        /// hand-held roll (±4.6°).
        Rich = "rich",
    }
);

choice!(
    /// How the synthetic world pairs indoor SfM frames (`data.indoor_pairs`).
    IndoorPairs, "indoor SfM pairs" {
        /// Frames t and t + gap as the camera took them (the default).
        Video = "video",
        /// Weakly rectified as Bian et al. 2020 rectify NYU v2 (the paper's indoor data): the
        /// second frame is rendered from its own position with the first frame's orientation,
        /// so the pair differs by a translation only. Rotation-dominated hand-held pairs carry
        /// little parallax, which is why that paper removes the rotation.
        Rectified = "rectified",
    }
);

choice!(
    /// Where learned SfM intrinsics come from (`model.intrinsics_model`, with
    /// `model.learn_intrinsics = true`).
    IntrinsicsModel, "learned intrinsics model" {
        /// The pose network's head predicts K for every pair (Gordon et al. 2019; METHOD.md
        /// §1.2; the default).
        Pair = "pair",
        /// One K for the camera: four learned numbers shared by every pair, through the same
        /// mappings as the head's (Fang et al. 2022 learn K per sequence). The weak evidence
        /// each pair gives about K adds up over all pairs instead of being re-guessed per pair.
        Camera = "camera",
    }
);

choice!(
    /// How the SfM warps take the depth network's scale (`model.sfm_scale`).
    SfmScale, "SfM depth scale" {
        /// As the network outputs it, `1 / (10·sigmoid + 0.01)` (METHOD.md §1.1; the default):
        /// the scale is set jointly with the pose network's translations.
        Free = "free",
        /// Both disparities of a pair divided by their joint mean before the warps and the
        /// geometry term (Wang et al. 2018, "Learning depth from monocular videos using direct
        /// methods", §3.1): the loss no longer depends on the depth network's scale, so nothing
        /// drives it to the range's near end, and the translations carry the scale. The
        /// predicted depth is then 1 / (disparity / its mean), mean inverse depth 1.
        PairMean = "pair-mean",
    }
);

choice!(
    /// Where the SfM loss's reverse pose `t_from_t1` comes from (`model.reverse_pose`).
    ReversePose, "SfM reverse pose" {
        /// A second pass of the pose network on (t+1, t), independent of the first (METHOD.md
        /// §1.2, SC-SfMLearner; the default). K is the mean of the two passes' intrinsics.
        Network = "network",
        /// The inverse of the forward pass's `t1_from_t`: `[Rᵀ | −Rᵀ·t]` (monodepth2 feeds the
        /// frames in temporal order once and inverts the transform for the other direction).
        /// The two warping directions then cannot disagree about the motion: a pose network
        /// that gives the same translation whichever frame comes first (the demo's SfM network
        /// does, outdoors) cannot satisfy both. One pass instead of two; K is the forward
        /// pass's.
        Inverse = "inverse",
    }
);

choice!(
    /// What the stereo disparity network sees (`model.stereo_input`).
    StereoInput, "stereo network input" {
        /// concat(left, right), 6 channels: the paper's network (METHOD.md §1.1).
        Concat = "concat",
        /// concat(left, right) plus a 1-D correlation volume of learned features over
        /// [`crate::model::correlation::SHIFTS`] disparities from 0 to `model.stereo_max_disp`
        /// (DispNetC-style): explicit matching evidence for small networks and budgets. Not the
        /// paper's network; an option for the demo's scale (issue 17). About twice the
        /// concat input's step time (tiny network at 192×128 on 2 AVX2 cores: 107 against 51 ms
        /// a Prop. step), mostly the encoder's first convolution on 6 + SHIFTS channels.
        Correlation = "correlation",
    }
);
