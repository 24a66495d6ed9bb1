"""PyTorch reference of coudepth's stereo and SfM training steps, for `coudepth bench --against-reference`.

The same graph as the Rust code (crates/coudepth/src/model, loss, geometry/warp.rs): ResNet18
encoder with torchvision names on left||right (6 channels), the monodepth2-style decoder
(reflection-padded 3x3 convolutions, ELU, nearest upsampling, sigmoid head), disparity =
0.3 * sigmoid as a width fraction on the right view's grid, the right view reconstructed from
the left with grid_sample (bilinear, zeros, align_corners=False), 0.15 * L1 + 0.85 * SSIM
(3x3 reflection-padded mean) and 0.1 * edge-aware smoothness on the mean-normalised disparity
with the left image's edges; Adam (betas 0.9 / 0.99), batch 1.
SfM (--mode sfm): the depth network (3 channels, 10 * sigmoid + 0.01) on frames t and t+1, the
pose + intrinsics network both ways (Euler Rx.Ry.Rz, softplus focal lengths, K averaged),
inverse warping with projected depth, auto-mask, geometry consistency with the self-discovered
weight, the area-scaled mask threshold, and 0.1 * smoothness (METHOD.md 2.3).

Weights and inputs come from safetensors files written by coudepth (read here without the
safetensors package). Prints one JSON line: the loss of the first forward, step times, peak RSS.
Plain PyTorch, eager, fp32 or bf16 autocast; torch pinned in requirements.txt.
"""
import argparse
import json
import resource
import struct
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def read_safetensors(path):
    with open(path, "rb") as f:
        raw = f.read()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8:8 + n])
    base = 8 + n
    out = {}
    kinds = {"F32": torch.float32, "F64": torch.float64, "I64": torch.int64}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        a, b = meta["data_offsets"]
        t = torch.frombuffer(bytearray(raw[base + a:base + b]), dtype=kinds[meta["dtype"]])
        out[name] = t.reshape(meta["shape"]).clone()
    return out


class BasicBlock(nn.Module):
    def __init__(self, i, o, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(i, o, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(o)
        self.conv2 = nn.Conv2d(o, o, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(o)
        self.downsample = None
        if stride != 1 or i != o:
            self.downsample = nn.Sequential(nn.Conv2d(i, o, 1, stride, 0, bias=False), nn.BatchNorm2d(o))

    def forward(self, x):
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        s = x if self.downsample is None else self.downsample(x)
        return F.relu(y + s)


class Encoder(nn.Module):
    def __init__(self, cin, ch, blocks):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, ch[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(ch[0])
        c = ch[0]
        for s in range(4):
            layer = []
            for b in range(blocks[s]):
                layer.append(BasicBlock(c if b == 0 else ch[s + 1], ch[s + 1], (1 if s == 0 else 2) if b == 0 else 1))
            setattr(self, f"layer{s + 1}", nn.Sequential(*layer))
            c = ch[s + 1]

    def forward(self, x):
        f0 = F.relu(self.bn1(self.conv1(x)))
        feats = [f0]
        h = F.max_pool2d(f0, 3, 2, 1)
        for s in range(4):
            h = getattr(self, f"layer{s + 1}")(h)
            feats.append(h)
        return feats


class Conv3x3(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.conv = nn.Conv2d(i, o, 3)

    def forward(self, x):
        return self.conv(F.pad(x, (1, 1, 1, 1), mode="reflect"))


class ConvBlock(Conv3x3):
    # The same parameters as Conv3x3 (`<name>.conv.weight`), followed by ELU.
    def forward(self, x):
        return F.elu(super().forward(x))


class Decoder(nn.Module):
    def __init__(self, enc, dec):
        super().__init__()
        for i in range(4, -1, -1):
            cin = enc[4] if i == 4 else dec[i + 1]
            setattr(self, f"upconv_{i}_0", ConvBlock(cin, dec[i]))
            skip = enc[i - 1] if i > 0 else 0
            setattr(self, f"upconv_{i}_1", ConvBlock(dec[i] + skip, dec[i]))
        self.dispconv_0 = Conv3x3(dec[0], 1)

    def forward(self, f):
        x = f[4]
        for i in range(4, -1, -1):
            x = getattr(self, f"upconv_{i}_0")(x)
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, f[i - 1]], 1)
            x = getattr(self, f"upconv_{i}_1")(x)
        return torch.sigmoid(self.dispconv_0(x))


class DispNet(nn.Module):
    def __init__(self, enc, blocks, dec, cin=6):
        super().__init__()
        self.encoder = Encoder(cin, enc, blocks)
        self.decoder = Decoder(enc, dec)

    def forward(self, x):
        return self.decoder(self.encoder(x))


def mean3(x):
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)


def ssim_term(x, y, c1=0.01 ** 2, c2=0.03 ** 2):
    mx, my = mean3(x), mean3(y)
    sx = mean3(x * x) - mx * mx
    sy = mean3(y * y) - my * my
    sxy = mean3(x * y) - mx * my
    n = (2 * mx * my + c1) * (2 * sxy + c2)
    d = (mx * mx + my * my + c1) * (sx + sy + c2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def smoothness(disp, img):
    d = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    dx = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    dy = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    ix = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def stereo_loss(net, left, right, max_disp=0.3):
    disp = net(torch.cat([left, right], 1)).float() * max_disp
    n, _, h, w = left.shape
    xs = ((torch.arange(w, dtype=left.dtype) * 2 + 1) / w - 1).view(1, 1, w).expand(n, h, w)
    ys = ((torch.arange(h, dtype=left.dtype) * 2 + 1) / h - 1).view(1, h, 1).expand(n, h, w)
    grid = torch.stack([xs + disp[:, 0] * 2, ys], 3)
    recon = F.grid_sample(left, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    photo = (0.15 * (recon - right).abs() + 0.85 * ssim_term(recon, right)).mean()
    return photo + 0.1 * smoothness(disp, left)


class PoseNet(nn.Module):
    """Pose + intrinsics generator: ResNet encoder on a||b, head squeeze/pose_0/pose_1/pose_2."""

    def __init__(self, enc, blocks, head):
        super().__init__()
        self.encoder = Encoder(6, enc, blocks)
        self.squeeze = nn.Conv2d(enc[4], head, 1)
        self.pose_0 = nn.Conv2d(head, head, 3, 1, 1)
        self.pose_1 = nn.Conv2d(head, head, 3, 1, 1)
        self.pose_2 = nn.Conv2d(head, 10, 1)

    def forward(self, a, b):
        f = self.encoder(torch.cat([a, b], 1))[4].float()
        x = self.pose_2(F.relu(self.pose_1(F.relu(self.pose_0(F.relu(self.squeeze(f)))))))
        out = x.mean(dim=(2, 3))
        h, w = a.shape[2], a.shape[3]
        p6 = out[:, :6] * 0.01
        t = p6[:, :3].unsqueeze(2)
        ca, sa, cb, sb, cc, sc = (torch.cos(p6[:, 3]), torch.sin(p6[:, 3]), torch.cos(p6[:, 4]), torch.sin(p6[:, 4]),
                                  torch.cos(p6[:, 5]), torch.sin(p6[:, 5]))
        z, o = torch.zeros_like(ca), torch.ones_like(ca)
        rx = torch.stack([o, z, z, z, ca, -sa, z, sa, ca], 1).view(-1, 3, 3)
        ry = torch.stack([cb, z, sb, z, o, z, -sb, z, cb], 1).view(-1, 3, 3)
        rz = torch.stack([cc, -sc, z, sc, cc, z, z, z, o], 1).view(-1, 3, 3)
        pose = torch.cat([rx @ ry @ rz, t], 2)
        fx = F.softplus(out[:, 6]) * w
        fy = F.softplus(out[:, 7]) * h
        cx = (out[:, 8] + 0.5) * w - 0.5
        cy = (out[:, 9] + 0.5) * h - 0.5
        k = torch.stack([fx, z, cx, z, fy, cy, z, z, o], 1).view(-1, 3, 3)
        return pose, k


class SfmNets(nn.Module):
    def __init__(self, enc, blocks, dec, head):
        super().__init__()
        self.depth = DispNet(enc, blocks, dec, cin=3)
        self.pose = PoseNet(enc, blocks, head)


def sample_at_pixels(img, pix):
    h, w = img.shape[2], img.shape[3]
    gx = (pix[..., 0] * 2 + 1) / w - 1
    gy = (pix[..., 1] * 2 + 1) / h - 1
    return F.grid_sample(img, torch.stack([gx, gy], 3), mode="bilinear", padding_mode="zeros", align_corners=False)


def project(depth, k, ref_from_target):
    n, _, h, w = depth.shape
    u = torch.arange(w, dtype=depth.dtype).view(1, 1, w).expand(1, h, w)
    v = torch.arange(h, dtype=depth.dtype).view(1, h, 1).expand(1, h, w)
    pix = torch.cat([u, v, torch.ones(1, h, w, dtype=depth.dtype)], 0).view(1, 3, h * w)
    cam = torch.linalg.inv(k) @ pix * depth.view(n, 1, h * w)
    p = ref_from_target[:, :, :3] @ cam + ref_from_target[:, :, 3:4]
    zc = p[:, 2:3].clamp(min=1e-3)
    proj = k @ (p / zc)
    return proj[:, :2].view(n, 2, h, w).permute(0, 2, 3, 1), zc.view(n, 1, h, w)


def direction(tgt, ref, d_tgt, d_ref, k, ref_from_target, min_mask):
    h, w = tgt.shape[2], tgt.shape[3]
    pix, z = project(d_tgt, k, ref_from_target)
    recon = sample_at_pixels(ref, pix)
    sampled = sample_at_pixels(d_ref, pix)
    u, v = pix[..., 0], pix[..., 1]
    valid = ((u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)).unsqueeze(1)
    diff = (tgt - recon).abs().clamp(0, 1)
    identity = (tgt - ref).abs().mean(1, keepdim=True)
    auto = ((diff.mean(1, keepdim=True) < identity) & valid).float().detach()
    depth_diff = ((sampled - z).abs() / (sampled + z)).clamp(0, 1)
    photo_map = (0.15 * diff + 0.85 * ssim_term(tgt, recon)) * (1 - depth_diff)
    mask3 = auto.expand_as(photo_map)
    count = float(mask3.sum())
    if count <= min_mask:
        zero = photo_map.sum() * 0
        return zero, zero
    return (photo_map * mask3).sum() / count, (depth_diff * auto).sum() / auto.sum().clamp(min=1)


def sfm_loss(nets, t, t1, beta=0.1):
    disp_t = nets.depth(t).float() * 10 + 0.01
    disp_t1 = nets.depth(t1).float() * 10 + 0.01
    p_f, k_f = nets.pose(t, t1)
    p_r, k_r = nets.pose(t1, t)
    k = (k_f + k_r) / 2
    h, w = t.shape[2], t.shape[3]
    min_mask = 1e4 * h * w / (256.0 * 320.0)
    d_t, d_t1 = 1 / disp_t, 1 / disp_t1
    pf, gf = direction(t, t1, d_t, d_t1, k, p_f, min_mask)
    pr, gr = direction(t1, t, d_t1, d_t, k, p_r, min_mask)
    smooth = smoothness(disp_t, t) + smoothness(disp_t1, t1)
    return (pf + pr) + 0.5 * (gf + gr) + beta * smooth


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--enc", default="64,64,128,256,512")
    ap.add_argument("--blocks", default="2,2,2,2")
    ap.add_argument("--dec", default="16,32,64,128,256")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast (CPU)")
    ap.add_argument("--mode", default="stereo", choices=["stereo", "sfm"])
    ap.add_argument("--head", type=int, default=256)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    ints = lambda s: [int(x) for x in s.split(",")]
    if a.mode == "stereo":
        net = DispNet(ints(a.enc), ints(a.blocks), ints(a.dec))
    else:
        net = SfmNets(ints(a.enc), ints(a.blocks), ints(a.dec), a.head)
    w = read_safetensors(a.weights)
    state = {k: v for k, v in w.items()}
    missing, unexpected = net.load_state_dict(state, strict=False)
    missing = [m for m in missing if not m.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise SystemExit(f"weights do not match the reference network: missing {missing[:5]}, unexpected {unexpected[:5]}")
    inp = read_safetensors(a.inputs)
    left, right = inp["left"], inp["right"]  # SfM: frames t and t+1
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, betas=(0.9, 0.99))
    times, first = [], None
    for i in range(a.warmup + a.steps):
        t = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.bf16):
            loss = stereo_loss(net, left, right) if a.mode == "stereo" else sfm_loss(net, left, right)
        loss.backward()
        opt.step()
        dt = (time.perf_counter() - t) * 1e3
        if first is None:
            first = float(loss)
        if i >= a.warmup:
            times.append(dt)
    times.sort()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"loss0": first, "median_ms": times[len(times) // 2], "min_ms": times[0], "max_ms": times[-1],
                      "peak_rss_mib": rss, "torch": torch.__version__, "bf16": a.bf16}))


if __name__ == "__main__":
    main()
