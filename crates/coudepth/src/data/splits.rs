//! The paper's protocol on the synthetic world: dataset groups, their pre-training / online /
//! test domains, and the ordered lists of frames each split holds.
//!
//! | group | plays the role of | pre-training | online (in order) |
//! |---|---|---|---|
//! | `outdoor` | KITTI | highway, residential | residential → city → campus |
//! | `indoor` | NYU v2 | rooms, corridor | office → kitchen |
//! | `weather` | virtual KITTI 2 | residential & city in clear, fog, dusk | the same in overcast, rain, night |
//!
//! Pre-training, online and test frames come from disjoint scene seeds, so test scenes are never
//! trained on (as the paper's test splits).

use super::sample::Sample;
use super::synthetic::{Domain, Look, SceneKind, Sequence};
pub use crate::config::Group;
use crate::config::{Config, DataConfig, Mode, Motion, Texture};
use crate::error::{Error, Result};
use std::collections::HashMap;

/// Which split of a group.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Split {
    /// Pre-training scenes.
    Pretrain,
    /// Online scenes (ordered stream).
    Online,
    /// Held-out test scenes.
    Test,
}

impl Group {
    /// The pre-training domains.
    pub fn pretrain_domains(self) -> Vec<Domain> {
        let d = |k, l| Domain { kind: k, look: l };
        match self {
            Group::Outdoor => vec![d(SceneKind::Highway, Look::Clear), d(SceneKind::Residential, Look::Clear)],
            Group::Indoor => vec![d(SceneKind::Rooms, Look::Clear), d(SceneKind::Corridor, Look::Clear)],
            Group::Weather => {
                let mut v = Vec::new();
                for l in [Look::Clear, Look::Fog, Look::Dusk] {
                    v.push(d(SceneKind::Residential, l));
                    v.push(d(SceneKind::City, l));
                }
                v
            }
        }
    }

    /// The online domains, in stream order.
    pub fn online_domains(self) -> Vec<Domain> {
        let d = |k, l| Domain { kind: k, look: l };
        match self {
            Group::Outdoor => {
                vec![d(SceneKind::Residential, Look::Clear), d(SceneKind::City, Look::Clear), d(SceneKind::Campus, Look::Clear)]
            }
            Group::Indoor => vec![d(SceneKind::Office, Look::Clear), d(SceneKind::Kitchen, Look::Clear)],
            Group::Weather => {
                let mut v = Vec::new();
                for l in [Look::Overcast, Look::Rain, Look::Night] {
                    v.push(d(SceneKind::Residential, l));
                    v.push(d(SceneKind::City, l));
                }
                v
            }
        }
    }

    /// Test domains: every domain the group trains on (pre-training and online).
    pub fn test_domains(self) -> Vec<Domain> {
        let mut v = self.pretrain_domains();
        for d in self.online_domains() {
            if !v.contains(&d) {
                v.push(d);
            }
        }
        v
    }

    fn seed_base(self, split: Split) -> u64 {
        let g = match self {
            Group::Outdoor => 0,
            Group::Indoor => 1,
            Group::Weather => 2,
        };
        let s = match split {
            Split::Pretrain => 0,
            Split::Online => 1,
            Split::Test => 2,
        };
        100_000 * (g * 3 + s + 1)
    }
}

/// One frame of the synthetic world: a domain, a scene seed, and a frame index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FrameRef {
    /// Domain.
    pub domain: Domain,
    /// Scene seed.
    pub seed: u64,
    /// Frames in that scene's sequence.
    pub frames: usize,
    /// Frame index (the video pair is (frame, frame + gap)).
    pub frame: usize,
    /// Frame gap of the video pair.
    pub gap: usize,
}

/// Checks `data.online_order`: each name one of the online group's online domains or a look
/// variant of one (`kitchen-night`: an online scene family in another look), each at most once,
/// and the synthetic world only (real datasets stream in their own order).
pub fn check_online_order(d: &DataConfig) -> Result<()> {
    if d.online_order.is_empty() {
        return Ok(());
    }
    if d.dataset != crate::config::Dataset::Synthetic {
        return Err(Error::config("data.online_order", "orders the synthetic world's online stream only"));
    }
    let allowed = d.online_group.online_domains();
    for (i, name) in d.online_order.iter().enumerate() {
        let dom = Domain::parse(name).map_err(|e| Error::config("data.online_order", e.to_string()))?;
        if !allowed.iter().any(|a| a.kind == dom.kind) {
            let known: Vec<String> = allowed.iter().map(|x| x.name()).collect();
            return Err(Error::config(
                "data.online_order",
                format!("'{name}' is not an online domain of the {} group ({}) nor a look of one", d.online_group, known.join(", ")),
            ));
        }
        if d.online_order[..i].contains(name) {
            return Err(Error::config("data.online_order", format!("'{name}' is listed twice")));
        }
    }
    Ok(())
}

/// The place that seeds `d`'s online scenes: its index in the group's `domains`, or for a look
/// variant of one of them (same scene family, another look) a place after every listed domain,
/// `len · (1 + look) + index`, so that a variant shows scenes of its own, not a listed domain's
/// scenes relit. `None` when `d`'s scene family is not in `domains`.
fn online_place(domains: &[Domain], d: Domain) -> Option<usize> {
    if let Some(i) = domains.iter().position(|x| *x == d) {
        return Some(i);
    }
    let i = domains.iter().position(|x| x.kind == d.kind)?;
    let look = Look::ALL.iter().position(|l| *l == d.look)?;
    Some(domains.len() * (1 + look) + i)
}

/// The frames of `split` of `group`, in order (online: domain after domain, sequence after
/// sequence, frame after frame). `master_seed` shifts every scene seed.
pub fn frames(cfg: &DataConfig, master_seed: u64, group: Group, split: Split) -> Vec<FrameRef> {
    let (domains, n_seq) = match split {
        Split::Pretrain => (group.pretrain_domains(), cfg.pretrain_sequences),
        Split::Online => (group.online_domains(), cfg.online_sequences),
        Split::Test => (group.test_domains(), cfg.test_sequences),
    };
    // Each domain's scenes are seeded by its place in the group's own list, so that
    // `data.online_order` reorders the stream without changing what each domain shows.
    let mut order: Vec<(usize, Domain)> = domains.iter().copied().enumerate().collect();
    if split == Split::Online && !cfg.online_order.is_empty() && group == cfg.online_group {
        order = cfg
            .online_order
            .iter()
            .filter_map(|n| Domain::parse(n).ok())
            .filter_map(|d| online_place(&domains, d).map(|i| (i, d)))
            .collect();
    }
    let n = cfg.frames_per_sequence;
    let mut out = Vec::new();
    for (di, domain) in order.iter() {
        let (di, domain) = (*di, domain);
        for s in 0..n_seq {
            let seed = master_seed.wrapping_mul(1_000_003) + group.seed_base(split) + (di as u64) * 1000 + s as u64;
            // The last frame has no successor. Video pairs use (i, i + gap): the SfM renderer
            // skips the frames whose partner would fall beyond the sequence.
            let gap = if group.indoor() { cfg.frame_gap_indoor } else { cfg.frame_gap }.max(1);
            let last = n - 1;
            let idx: Vec<usize> = match split {
                Split::Test => (0..last).step_by(cfg.test_stride).collect(),
                _ => (0..last).collect(),
            };
            for frame in idx {
                out.push(FrameRef { domain: *domain, seed, frames: n, frame, gap });
            }
        }
    }
    out
}

/// Builds sequences on demand and keeps them (scene layouts are cheap but not free), all with
/// the same camera motion, shake and texture.
pub struct World {
    cache: HashMap<(Domain, u64, usize), Sequence>,
    shake: f64,
    texture: Texture,
    motion: Motion,
    /// `data.indoor_pairs = "rectified"`: indoor sequences pair their frames rectified.
    rectify_indoor: bool,
}

impl World {
    /// An empty cache for the world of `data`: every sequence gets its camera motion
    /// (`data.motion`), shake (`data.camera_shake`, radians), surface texture (`data.texture`)
    /// and, indoors, its pairing (`data.indoor_pairs`).
    pub fn new(data: &DataConfig) -> Self {
        let rectify_indoor = data.indoor_pairs == crate::config::IndoorPairs::Rectified;
        World { cache: HashMap::new(), shake: data.camera_shake, texture: data.texture, motion: data.motion, rectify_indoor }
    }
    /// The sequence a frame belongs to.
    pub fn sequence(&mut self, f: &FrameRef) -> &Sequence {
        let (shake, texture, motion) = (self.shake, self.texture, self.motion);
        let rectified = self.rectify_indoor && f.domain.kind.indoor();
        self.cache.entry((f.domain, f.seed, f.frames)).or_insert_with(|| {
            Sequence::new(f.domain, f.seed, f.frames)
                .with_motion(motion)
                .with_shake(shake)
                .with_texture(texture)
                .with_rectified_pairs(rectified)
        })
    }
}

/// Renders the samples of `split` of `group` for `cfg.mode` (stereo pairs or video pairs) at the
/// config's resolution.
pub fn render_split(cfg: &Config, group: Group, split: Split, on_frame: &mut dyn FnMut()) -> Vec<Sample> {
    render_split_sampled(cfg, group, split, usize::MAX, on_frame)
}

/// [`render_split`] thinned to at most `max` samples, evenly spaced over the split (every
/// ⌈n / max⌉-th from the first), rendering only those: for statistics of a split, such as
/// the mean depth map of the pre-training frames, at a fraction of the cost.
///
/// The frames are rendered on as many threads as libtorch has now (`runtime.threads`, or fewer
/// where the contention governor lowered it; the renderer runs between the network's steps,
/// never beside them), at most one per 8 frames, each over a contiguous run of the split with
/// a [`World`] of its own. A frame is a pure function of its [`FrameRef`] and the world's
/// settings, so the samples are the same, in the same order, for any thread count.
pub fn render_split_sampled(cfg: &Config, group: Group, split: Split, max: usize, on_frame: &mut dyn FnMut()) -> Vec<Sample> {
    let mut refs = frames(&cfg.data, cfg.seed, group, split);
    if cfg.mode == Mode::Sfm {
        refs.retain(|f| f.frame + f.gap < f.frames);
    }
    let step = refs.len().div_ceil(max.max(1)).max(1);
    let refs: Vec<FrameRef> = refs.into_iter().step_by(step).collect();
    let threads = (tch::get_num_threads().max(1) as usize).min(refs.len().div_ceil(MIN_FRAMES_PER_THREAD)).max(1);
    render_frames(cfg, &refs, threads, on_frame)
}

/// Fewest frames a rendering thread is started for: below it the thread costs more than it saves.
const MIN_FRAMES_PER_THREAD: usize = 8;

/// Renders `refs` in order for `cfg.mode` at the config's resolution on `threads` threads (the
/// calling one included), calling `on_frame` on the calling thread once per rendered frame.
fn render_frames(cfg: &Config, refs: &[FrameRef], threads: usize, on_frame: &mut dyn FnMut()) -> Vec<Sample> {
    let (w, h) = (cfg.data.width, cfg.data.height);
    let render = |world: &mut World, f: &FrameRef| {
        let seq = world.sequence(f);
        match cfg.mode {
            Mode::Stereo => Sample::Stereo(seq.stereo(f.frame, w, h)),
            Mode::Sfm => Sample::Video(seq.video_pair(f.frame, f.frame + f.gap, w, h)),
        }
    };
    // The calling thread takes the first run; each other thread one of the rest (none for one).
    let chunk = refs.len().div_ceil(threads.max(1)).max(1);
    let (first, rest) = refs.split_at(chunk.min(refs.len()));
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut reported = 0;
    let mut out = Vec::with_capacity(refs.len());
    std::thread::scope(|scope| {
        let workers: Vec<_> = rest
            .chunks(chunk)
            .map(|part| {
                let (render, done) = (&render, &done);
                scope.spawn(move || {
                    let mut world = World::new(&cfg.data);
                    part.iter()
                        .map(|f| {
                            let s = render(&mut world, f);
                            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            s
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        // The calling thread renders the first run and reports everyone's progress.
        let mut world = World::new(&cfg.data);
        for f in first {
            out.push(render(&mut world, f));
            let n = done.load(std::sync::atomic::Ordering::Relaxed) + out.len();
            for _ in reported..n {
                on_frame();
            }
            reported = n;
        }
        for wkr in workers {
            // A renderer thread that panicked has a bug, not a user error: re-raise it here.
            out.extend(wkr.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
    });
    for _ in reported..out.len() {
        on_frame();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn a_sampled_split_is_every_kth_sample_of_the_full_one() {
        let mut c = Config::tiny();
        c.mode = Mode::Sfm;
        let full = render_split(&c, Group::Indoor, Split::Test, &mut || {});
        let some = render_split_sampled(&c, Group::Indoor, Split::Test, 10, &mut || {});
        let step = full.len().div_ceil(10);
        assert!(step > 1 && some.len() <= 10 && some.len() == full.len().div_ceil(step), "{} of {}", some.len(), full.len());
        for (i, s) in some.iter().enumerate() {
            assert_eq!(s.id(), full[i * step].id());
        }
        assert_eq!(render_split_sampled(&c, Group::Indoor, Split::Test, usize::MAX, &mut || {}).len(), full.len());
    }

    #[test]
    fn frames_rendered_on_several_threads_are_the_ones_one_thread_renders_in_its_order() {
        for mode in [Mode::Stereo, Mode::Sfm] {
            let mut c = Config::tiny();
            c.mode = mode;
            c.data.frames_per_sequence = 6;
            let mut refs = frames(&c.data, c.seed, Group::Weather, Split::Pretrain);
            refs.retain(|f| f.frame + f.gap < f.frames);
            refs.truncate(13);
            let mut ticks = [0usize; 2];
            let one = render_frames(&c, &refs, 1, &mut || ticks[0] += 1);
            let three = render_frames(&c, &refs, 3, &mut || ticks[1] += 1);
            assert_eq!(ticks, [refs.len(); 2], "one progress tick per frame");
            assert_eq!(one.len(), refs.len());
            assert_eq!(three.len(), refs.len());
            for (k, (a, b)) in one.iter().zip(&three).enumerate() {
                // Debug prints every f32 exactly (shortest round-trip form): equal text, equal bits.
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "{mode:?} frame {k} ({})", a.id());
            }
        }
    }

    #[test]
    fn splits_use_disjoint_scenes() {
        let c = Config::tiny();
        for g in [Group::Outdoor, Group::Indoor, Group::Weather] {
            let seeds = |s| frames(&c.data, 0, g, s).iter().map(|f| f.seed).collect::<std::collections::HashSet<_>>();
            let (p, o, t) = (seeds(Split::Pretrain), seeds(Split::Online), seeds(Split::Test));
            assert!(p.is_disjoint(&o) && p.is_disjoint(&t) && o.is_disjoint(&t));
            assert!(!p.is_empty() && !o.is_empty() && !t.is_empty());
        }
    }

    #[test]
    fn rectified_indoor_pairs_are_rectified_indoors_only() {
        // data.indoor_pairs = "rectified": the world's indoor sequences pair without rotation,
        // the outdoor ones as filmed.
        let mut c = Config::tiny();
        c.data.indoor_pairs = crate::config::IndoorPairs::Rectified;
        let mut world = World::new(&c.data);
        for (g, rectified) in [(Group::Indoor, true), (Group::Outdoor, false)] {
            let f = &frames(&c.data, 0, g, Split::Pretrain)[3];
            let v = world.sequence(f).video_pair(f.frame, f.frame + f.gap, 96, 64);
            let angle = v.t_from_t1.unwrap().rotation_angle();
            assert_eq!(angle < 1e-9, rectified, "{g:?}: pair rotation {angle} rad");
        }
    }

    #[test]
    fn online_stream_is_ordered_domain_after_domain() {
        let c = Config::tiny();
        let f = frames(&c.data, 0, Group::Outdoor, Split::Online);
        let names: Vec<String> = f.iter().map(|x| x.domain.name()).collect();
        let mut changes = vec![names[0].clone()];
        for w in names.windows(2) {
            if w[0] != w[1] {
                changes.push(w[1].clone());
            }
        }
        assert_eq!(changes, vec!["residential", "city", "campus"]);
    }

    #[test]
    fn a_reordered_stream_shows_each_domain_with_the_same_scenes() {
        let mut c = Config::tiny();
        c.data.online_group = Group::Weather;
        let default = frames(&c.data, 0, Group::Weather, Split::Online);
        c.set("data.online_order=['residential-overcast', 'residential-rain', 'city-night']").unwrap();
        let f = frames(&c.data, 0, Group::Weather, Split::Online);
        let per = default.len() / 6;
        assert_eq!(f.len(), 3 * per, "three of the six domains");
        let names: Vec<String> = f.iter().step_by(per).map(|x| x.domain.name()).collect();
        assert_eq!(names, ["residential-overcast", "residential-rain", "city-night"]);
        for x in &f {
            assert!(default.contains(x), "{x:?} is not a frame of the default stream");
        }
        check_online_order(&c.data).unwrap();
        // Names outside the group, twice, or on real data are refused naming the key.
        for bad in ["data.online_order=['campus']", "data.online_order=['city-rain', 'city-rain']", "data.online_order=['fog']"] {
            let mut b = c.clone();
            b.set(bad).unwrap();
            let e = check_online_order(&b.data).unwrap_err().to_string();
            assert!(e.contains("data.online_order"), "{bad}: {e}");
            let e = crate::data::groups::split_set(&b, Group::Weather, Split::Online).err().unwrap().to_string();
            assert!(e.contains("data.online_order"), "{bad}: {e}");
        }
        let mut r = c.clone();
        r.data.dataset = crate::config::Dataset::Real;
        assert!(check_online_order(&r.data).unwrap_err().to_string().contains("data.online_order"));
    }

    #[test]
    fn a_look_variant_of_an_online_domain_streams_scenes_of_its_own() {
        let mut c = Config::tiny();
        c.data.online_group = Group::Indoor;
        let default = frames(&c.data, 0, Group::Indoor, Split::Online);
        c.set("data.online_order=['office', 'kitchen', 'kitchen-night']").unwrap();
        check_online_order(&c.data).unwrap();
        let f = frames(&c.data, 0, Group::Indoor, Split::Online);
        let per = default.len() / 2;
        assert_eq!(f.len(), 3 * per);
        // The first two domains are the default stream's frames; the variant has the kitchen's
        // look changed and seeds no other domain uses.
        assert_eq!(f[..2 * per], default[..]);
        let night = &f[2 * per..];
        assert!(night.iter().all(|x| x.domain.name() == "kitchen-night"));
        let used: Vec<u64> = f[..2 * per].iter().map(|x| x.seed).collect();
        assert!(night.iter().all(|x| !used.contains(&x.seed)), "the variant reuses a listed domain's scenes");
        // Every other look of every online family has seeds of its own too.
        let mut seeds = std::collections::HashSet::new();
        for kind in ["office", "kitchen"] {
            for look in Look::ALL {
                let d = Domain { kind: Domain::parse(kind).unwrap().kind, look };
                let place = online_place(&Group::Indoor.online_domains(), d).unwrap();
                assert!(seeds.insert(place), "{} shares place {place}", d.name());
            }
        }
        // A family the group does not stream online is still refused.
        let mut b = c.clone();
        b.set("data.online_order=['rooms-night']").unwrap();
        assert!(check_online_order(&b.data).unwrap_err().to_string().contains("nor a look of one"));
    }
}
