//! The optimiser step as one pass over memory on the CPU: Adam, and for the regularising methods
//! the penalty's gradient `scale·|θ|·sign(θ − anchor)`, the value `L_reg = Σ|θ|·|θ − anchor|`
//! and the anchor copy, fused per element.
//!
//! Both steps are memory-bound (a few flops per 4-byte element over 11–22 M parameters): as
//! separate libtorch ops they stream the parameter-sized arrays about 33 times per step (Adam's
//! lerp, square, lerp, sqrt, scale, shift, addcdiv; the penalty's difference, abs, sign,
//! product, dot, scale, add, copy), fused they stream them 9 times (read θ, g, m, v, anchor;
//! write θ, m, v, anchor). The per-element arithmetic is libtorch's (its `lerp` form, f32).
//!
//! This is the crate's one module with `unsafe`: libtorch owns the memory, and tch has no safe
//! mutable view of it. [`view`] checks, for every tensor, CPU, f32, contiguous, the expected
//! length, and that no two of them overlap; then the slices are the only access to that memory
//! while the step runs (libtorch runs no op on them meanwhile: the caller holds them borrowed).
#![allow(unsafe_code)]

use tch::{Device, Kind, Tensor};

/// Adam's constants for one step (PyTorch's rule, bias corrections folded in).
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    /// 1 − β1 (the lerp weight of m).
    pub w1: f32,
    /// 1 − β2 (the lerp weight of v).
    pub w2: f32,
    /// lr / (1 − β1ᵗ).
    pub step_size: f32,
    /// 1 / √(1 − β2ᵗ).
    pub inv_sqrt_bc2: f32,
    /// ε.
    pub eps: f32,
}

/// One parameter's tensors: θ, its gradient, Adam's m and v, and the anchor when regularising.
pub struct Slot<'a> {
    /// θ.
    pub p: &'a Tensor,
    /// ∂L/∂θ (read only).
    pub g: &'a Tensor,
    /// First moment.
    pub m: &'a Tensor,
    /// Second moment.
    pub v: &'a Tensor,
    /// θ one step earlier (the regulariser's anchor); replaced by θ before the update.
    pub a: Option<&'a Tensor>,
}

/// Whether the fused path can run on `t`: a CPU f32 contiguous tensor.
pub fn eligible(t: &Tensor) -> bool {
    t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous() && t.defined()
}

struct Views<'a> {
    p: &'a mut [f32],
    g: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
    a: Option<&'a mut [f32]>,
}

/// Mutable views of a slot's memory, or `None` when the fused path does not apply (wrong
/// device/kind/layout, a length mismatch, or overlapping storage).
fn view<'a>(s: &Slot<'a>) -> Option<Views<'a>> {
    let n = s.p.numel();
    let mut all = vec![s.p, s.g, s.m, s.v];
    all.extend(s.a);
    if !all.iter().all(|t| eligible(t) && t.numel() == n) {
        return None;
    }
    let ranges: Vec<(usize, usize)> = all.iter().map(|t| (t.data_ptr() as usize, t.data_ptr() as usize + 4 * n)).collect();
    for (i, x) in ranges.iter().enumerate() {
        if ranges[i + 1..].iter().any(|y| x.0 < y.1 && y.0 < x.1) {
            return None;
        }
    }
    // SAFETY: each pointer addresses `n` contiguous, initialised f32 values owned by a live
    // tensor borrowed for 'a; the ranges were checked pairwise disjoint, so the mutable
    // slices do not alias each other or the shared gradient slice, and nothing else reads or
    // writes this memory while the views live (no libtorch op runs on these tensors meanwhile).
    unsafe {
        let mut_slice = |t: &Tensor| std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n);
        Some(Views {
            p: mut_slice(s.p),
            g: std::slice::from_raw_parts(s.g.data_ptr() as *const f32, n),
            m: mut_slice(s.m),
            v: mut_slice(s.v),
            a: s.a.map(mut_slice),
        })
    }
}

/// libtorch's lerp: `a + w·(b − a)` for w < 0.5, else `b − (1 − w)·(b − a)`.
#[inline(always)]
fn lerp(a: f32, b: f32, w: f32) -> f32 {
    if w < 0.5 { a + w * (b - a) } else { b - (1.0 - w) * (b - a) }
}

/// Lanes of the penalty's partial sums (lets the compiler vectorise the reduction).
const LANES: usize = 16;

/// The fused update of one chunk; returns its Σ|θ|·|θ − anchor| (0 without an anchor).
fn chunk(v: Views, h: AdamStep, scale: f32) -> f64 {
    let Views { p, g, m, v, a } = v;
    let adam = |p: &mut f32, g: f32, m: &mut f32, v: &mut f32| {
        *m = lerp(*m, g, h.w1);
        *v = lerp(*v, g * g, h.w2);
        *p -= h.step_size * *m / (v.sqrt() * h.inv_sqrt_bc2 + h.eps);
    };
    let Some(a) = a else {
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            adam(p, *g, m, v);
        }
        return 0.0;
    };
    // The penalty term in LANES-wide partial sums (fixed-size arrays keep them in registers),
    // added up in f64 per block.
    let (pc, pr) = p.as_chunks_mut::<LANES>();
    let (gc, gr) = g.as_chunks::<LANES>();
    let (mc, mr) = m.as_chunks_mut::<LANES>();
    let (vc, vr) = v.as_chunks_mut::<LANES>();
    let (ac, ar) = a.as_chunks_mut::<LANES>();
    let one = |p: &mut f32, g: f32, m: &mut f32, v: &mut f32, a: &mut f32| -> f32 {
        let d = *p - *a;
        let w = p.abs();
        // sign(d) with sign(0) = 0, branch-free.
        let sign = f32::from(u8::from(d > 0.0)) - f32::from(u8::from(d < 0.0));
        *a = *p;
        adam(p, g + scale * (w * sign), m, v);
        w * d.abs()
    };
    let mut total = 0.0f64;
    let mut lanes = [0.0f32; LANES];
    for (k, ((((p, g), m), v), a)) in pc.iter_mut().zip(gc).zip(mc.iter_mut()).zip(vc.iter_mut()).zip(ac.iter_mut()).enumerate() {
        for j in 0..LANES {
            lanes[j] += one(&mut p[j], g[j], &mut m[j], &mut v[j], &mut a[j]);
        }
        if k % 256 == 255 {
            total += lanes.iter().map(|&x| x as f64).sum::<f64>();
            lanes = [0.0; LANES];
        }
    }
    total += lanes.iter().map(|&x| x as f64).sum::<f64>();
    for ((((p, g), m), v), a) in pr.iter_mut().zip(gr).zip(mr.iter_mut()).zip(vr.iter_mut()).zip(ar.iter_mut()) {
        total += one(p, *g, m, v, a) as f64;
    }
    total
}

/// Elements per work item: small enough to balance two to a few dozen threads, large enough
/// that splitting costs nothing.
const PIECE: usize = 1 << 16;

/// Runs the fused step over `slots` on `threads` threads. Returns `(L_reg, done)`: `done[i]`
/// is false for a slot the fused path could not take (the caller updates it another way).
/// `scale` = γ·D_t multiplies the penalty's gradient (slots without an anchor ignore it).
///
/// # Safety
/// While this runs, nothing else may read or write the memory of any slot's tensors: no
/// libtorch op on them (on any thread), no other view of them. Borrowing the slots does not
/// ensure that — a `Tensor` is a shared handle, and a clone of it elsewhere reaches the same
/// storage. The caller (the optimiser, under `no_grad`, with the tensors it owns) guarantees
/// it. Each slot's tensors are checked to be CPU f32, contiguous, of one length and pairwise
/// disjoint before any slice is made; a slot that fails is left to the caller (`done = false`).
pub(crate) unsafe fn step(slots: &[Slot], h: AdamStep, scale: f32, threads: usize) -> (f64, Vec<bool>) {
    let mut done = Vec::with_capacity(slots.len());
    let mut pieces: Vec<Views> = Vec::new();
    for s in slots {
        match view(s) {
            Some(v) => {
                done.push(true);
                split(v, &mut pieces);
            }
            None => done.push(false),
        }
    }
    let total: usize = pieces.iter().map(|p| p.p.len()).sum();
    let threads = threads.clamp(1, 64).min(pieces.len().max(1));
    // Contiguous runs of pieces of about equal size, one per thread; partial sums are added in
    // piece order so L_reg does not depend on scheduling.
    let per = total.div_ceil(threads).max(1);
    let mut groups: Vec<Vec<Views>> = vec![Vec::new()];
    let mut filled = 0;
    for p in pieces {
        if filled >= per && groups.len() < threads {
            groups.push(Vec::new());
            filled = 0;
        }
        filled += p.p.len();
        if let Some(g) = groups.last_mut() {
            g.push(p);
        }
    }
    let run = |g: Vec<Views>| g.into_iter().map(|v| chunk(v, h, scale)).collect::<Vec<f64>>();
    let mut sums: Vec<Vec<f64>> = Vec::new();
    std::thread::scope(|sc| {
        let mut rest = groups.into_iter();
        let first = rest.next();
        let handles: Vec<_> = rest.map(|g| sc.spawn(move || run(g))).collect();
        sums.push(first.map(run).unwrap_or_default());
        for hd in handles {
            // A worker's panic (a bug in `chunk`) is the caller's, not a silently skipped update.
            match hd.join() {
                Ok(v) => sums.push(v),
                Err(e) => std::panic::resume_unwind(e),
            }
        }
    });
    (sums.iter().flatten().sum(), done)
}

/// Cuts a slot's views into work items of at most PIECE elements.
fn split<'a>(v: Views<'a>, out: &mut Vec<Views<'a>>) {
    let Views { p, g, m, v, a } = v;
    let mut anchors = a.map(|a| a.chunks_mut(PIECE));
    for (((p, g), m), v) in p.chunks_mut(PIECE).zip(g.chunks(PIECE)).zip(m.chunks_mut(PIECE)).zip(v.chunks_mut(PIECE)) {
        out.push(Views { p, g, m, v, a: anchors.as_mut().and_then(|it| it.next()) });
    }
}

#[cfg(test)]
mod tests {
    use crate::continual::Regularizer;
    use crate::train::Adam;
    use tch::{Device, Kind, Tensor, nn};

    /// Deterministic pseudo-random values (no global RNG: tests run in parallel).
    fn wave(shape: &[i64], seed: f64) -> Tensor {
        let n: i64 = shape.iter().product();
        (Tensor::arange(n, (Kind::Float, Device::Cpu)) * 12.9898 + seed).sin().view(shape) * 1.5
    }

    /// A VarStore with a large parameter (several pieces, so several threads) and two small ones.
    fn setup(seed: f64) -> (nn::VarStore, Vec<Tensor>) {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut ps = Vec::new();
        for (name, shape) in [("big", vec![3, 100_001]), ("small", vec![7]), ("t", vec![64, 33])] {
            let p = vs.root().var(name, &shape, nn::Init::Const(0.0));
            tch::no_grad(|| p.shallow_clone().copy_(&wave(&shape, seed)));
            ps.push(p);
        }
        (vs, ps)
    }

    fn backward(ps: &[Tensor], k: i64) {
        // Gradients that change with θ and the step: Σ c·θ² with c fixed per element.
        let mut total = Tensor::zeros([], (Kind::Float, Device::Cpu));
        for p in ps {
            let c = wave(&p.size(), 7.0 + k as f64);
            total = total + (p * p * c).sum(Kind::Float);
        }
        total.backward();
    }

    #[test]
    fn fused_adam_and_regulariser_equal_the_libtorch_ops() {
        // Reference: reg.apply (libtorch ops) then Adam's libtorch path (forced by a
        // non-matching name list); fused: step_with_penalty. Three steps, D_t varying.
        let (vs_a, pa) = setup(3.0);
        let (vs_b, pb) = setup(3.0);
        let mut opt_a = Adam::new(&vs_a, 1e-2, 0.9, 0.99);
        let mut opt_b = Adam::new(&vs_b, 1e-2, 0.9, 0.99);
        let mut reg_a = Regularizer::new(&vs_a, 0.01);
        let mut reg_b = Regularizer::new(&vs_b, 0.01);
        for k in 0..3 {
            let scale = 0.01 * (1.0 + k as f64);
            for (o, p) in [(&mut opt_a, &pa), (&mut opt_b, &pb)] {
                o.zero_grad();
                backward(p, k);
            }
            // libtorch ops for A: the gradient with the penalty, then the unfused update.
            let la = reg_a.apply(scale);
            opt_a.step_unfused();
            let lb = opt_b.step_with_penalty(&mut reg_b, scale);
            assert!((la - lb).abs() <= 1e-5 * la.abs().max(1.0), "step {k}: L_reg {la} vs {lb}");
            if k == 0 {
                assert_eq!(la, 0.0, "the first anchor is θ itself");
            } else {
                assert!(la > 0.0);
            }
            for (x, y) in pa.iter().zip(&pb) {
                let d = (x - y).abs().max().double_value(&[]);
                assert!(d < 1e-6, "step {k}: θ differs by {d}");
            }
            for i in 0..3 {
                let d = (reg_a.anchor(i) - reg_b.anchor(i)).abs().max().double_value(&[]);
                assert!(d < 1e-6, "anchor {i} differs by {d}");
            }
        }
        // Adam alone, fused vs libtorch.
        let (vs_c, pc) = setup(4.0);
        let (vs_d, pd) = setup(4.0);
        let mut opt_c = Adam::new(&vs_c, 1e-3, 0.9, 0.999);
        let mut opt_d = Adam::new(&vs_d, 1e-3, 0.9, 0.999);
        for k in 0..2 {
            for (o, p) in [(&mut opt_c, &pc), (&mut opt_d, &pd)] {
                o.zero_grad();
                backward(p, k);
            }
            opt_c.step_unfused();
            opt_d.step();
            for (x, y) in pc.iter().zip(&pd) {
                assert!((x - y).abs().max().double_value(&[]) < 1e-6);
            }
        }
    }

    #[test]
    fn tensors_the_fused_path_cannot_take_fall_back() {
        let a = Tensor::zeros([4, 3], (Kind::Float, Device::Cpu));
        assert!(super::eligible(&a));
        assert!(!super::eligible(&a.tr()));
        assert!(!super::eligible(&a.to_kind(Kind::Double)));
        // Overlapping memory (θ passed as its own moment) is refused, not aliased.
        let g = Tensor::ones([12], (Kind::Float, Device::Cpu));
        let p = Tensor::zeros([12], (Kind::Float, Device::Cpu));
        let m = Tensor::zeros([12], (Kind::Float, Device::Cpu));
        let h = super::AdamStep { w1: 0.1, w2: 0.01, step_size: 0.1, inv_sqrt_bc2: 10.0, eps: 1e-8 };
        let s = super::Slot { p: &p, g: &g, m: &m, v: &m, a: None };
        // SAFETY: these tensors are local to the test and no other op runs meanwhile.
        let (_, done) = unsafe { super::step(&[s], h, 0.0, 2) };
        assert_eq!(done, vec![false]);
        assert_eq!(p.abs().sum(Kind::Float).double_value(&[]), 0.0);
    }
}
