"""Forward warp (ego-motion compensation) against backward warp (object-motion compensation) on the CPU.

Prints, for a 256-channel feature map at 128x256 and an RGB image at 512x1024, the time of ``forward_warp``, of
``backward_warp`` on the same tensor and their ratio, for inference and for a training step (forward and backward
pass). For comparison it also times the design we did not choose, softmax splatting (Niklaus & Liu 2020), which
splats every channel bilinearly with weights ``exp(-alpha z)``, and prints both designs' accuracy on an analytic
scene. ``docs/geometry.md`` quotes the tables.

Times are the minimum over interleaved repetitions, which is robust to other processes sharing the CPU.

    PYTHONPATH=. python benchmarks/warp.py [--threads N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from filterkit.arguments import whole_number
from filterkit.geometry import (
    backproject,
    backward_warp,
    forward_warp,
    invert_pose,
    pose_vec_to_mat,
    project,
    rigid_flow,
)

CASES = [("features 256ch @ 128x256", 256, 128, 256), ("RGB @ 512x1024", 3, 512, 1024)]


def cityscapes_camera(H: int, W: int) -> torch.Tensor:
    """Cityscapes intrinsics (fx = fy = 2262.5 px at 2048 wide) at width ``W``."""
    f = 2262.52 * W / 2048
    return torch.tensor([[[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]]])


def street_scene(C: int, H: int, W: int) -> tuple[torch.Tensor, ...]:
    """A road (ground plane 1.5 m below the camera) up to 80 m, a car-sized box 8 m ahead, and a driving step."""
    K = cityscapes_camera(H, W)
    rows = torch.arange(H, dtype=torch.float32).view(H, 1)
    depth = (1.5 * K[0, 1, 1] / (rows - K[0, 1, 2]).clamp(min=1e-3)).clamp(max=80.0).expand(H, W).clone()
    depth[H * 2 // 5 : H * 3 // 5, W * 2 // 5 : W * 3 // 5] = 8.0
    src = torch.rand(1, C, H // 8, W // 8)
    src = torch.nn.functional.interpolate(src, size=(H, W), mode="bilinear", align_corners=False)
    T = pose_vec_to_mat(torch.tensor([[0.05, 0.0, -1.0, 0.002, 0.01, 0.001]]))  # 1 m forward, slight turn
    return src, depth[None, None], T, K


def softmax_splat(src: torch.Tensor, depth: torch.Tensor, T: torch.Tensor, K: torch.Tensor, alpha: float = 20.0):
    """Softmax splatting (Niklaus & Liu 2020) with importance ``-alpha`` * normalised depth: the rejected design."""
    B, C, H, W = src.shape
    points = backproject(depth, K).view(B, 3, H * W)
    pixels, z = project((T[:, :3, :3] @ points + T[:, :3, 3:]).view(B, 3, H, W), K)
    x, y = pixels[:, 0].reshape(B, -1), pixels[:, 1].reshape(B, -1)
    z = z.reshape(B, -1)
    importance = torch.exp(-alpha * (z - z.amin(1, keepdim=True)) / (z.amax(1, keepdim=True) - z.amin(1, True)))
    ones = torch.ones_like(z)[:, None]
    values = torch.cat((src.reshape(B, C, -1) * importance[:, None], importance[:, None], ones), 1)
    x0, y0 = x.floor(), y.floor()
    out = src.new_zeros(B, C + 2, H * W + 1)
    for dx in (0, 1):
        for dy in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            w = (1 - (x - xi).abs()) * (1 - (y - yi).abs())
            ok = (xi >= 0) & (xi <= W - 1) & (yi >= 0) & (yi <= H - 1) & (z > 1e-3)
            index = torch.where(ok, yi * W + xi, H * W).long()
            out = out.scatter_add(2, index[:, None].expand(-1, C + 2, -1), values * w[:, None])
    out = out[..., : H * W]
    valid = out[:, C + 1 :] > 0.5  # at least half a pixel's worth of bilinear weight landed here
    warped = (out[:, :C] / out[:, C : C + 1].clamp(min=1e-30)).masked_fill(~valid, 0.0)
    return warped.view(B, C, H, W), valid.view(B, 1, H, W).float()


def best_times(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Minimum time (ms) of each function over ``repeats`` interleaved rounds.

    With one thread the clock is the thread's CPU time, which other processes on the machine do not inflate;
    with more, wall time.
    """
    clock = time.thread_time if torch.get_num_threads() == 1 else time.perf_counter
    best = dict.fromkeys(fns, float("inf"))
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            start = clock()
            fn()
            best[name] = min(best[name], (clock() - start) * 1e3)
    return best


def train_step(warp: Callable[..., tuple[torch.Tensor, torch.Tensor]], *inputs: torch.Tensor) -> Callable[[], None]:
    """A warp followed by a backward pass to every floating input that requires a gradient."""
    leaves = [x.detach().requires_grad_(True) for x in inputs]

    def step() -> None:
        warped, valid = warp(*leaves)
        (warped * valid).sum().backward()

    return step


def time_case(C: int, H: int, W: int, repeats: int) -> tuple[dict[str, float], dict[str, float]]:
    """Inference and training-step times (ms) of each design on the street scene at ``C x H x W``."""
    src, depth, T, K = street_scene(C, H, W)
    flow = rigid_flow(depth, invert_pose(T), K)  # the inverse warp of the same motion, as if depth were the target's
    with torch.no_grad():
        infer = best_times({
            "backward_warp": lambda: backward_warp(src, flow),
            "forward_warp": lambda: forward_warp(src, depth, T, K),
            "forward_warp, fill_cracks=False": lambda: forward_warp(src, depth, T, K, fill_cracks=False),
            "softmax splatting (rejected)": lambda: softmax_splat(src, depth, T, K),
        }, repeats)  # fmt: skip
    train = best_times({
        "backward_warp": train_step(backward_warp, src, flow),
        "forward_warp": train_step(lambda s, d, p: forward_warp(s, d, p, K), src, depth, T),
        "forward_warp, fill_cracks=False": train_step(
            lambda s, d, p: forward_warp(s, d, p, K, fill_cracks=False), src, depth, T),
        "softmax splatting (rejected)": train_step(lambda s, d, p: softmax_splat(s, d, p, K), src, depth, T),
    }, max(1, repeats // 2))  # fmt: skip
    return infer, train


def timing_table(repeats: int) -> None:
    print("| tensor | op | inference ms | ratio | training step ms | ratio |")
    print("|---|---|---:|---:|---:|---:|")
    for label, C, H, W in CASES:
        infer, train = time_case(C, H, W, repeats)
        base_i, base_t = infer["backward_warp"], train["backward_warp"]
        for name in infer:
            print(
                f"| {label} | {name} | {infer[name]:.1f} | {infer[name] / base_i:.2f}x "
                f"| {train[name]:.1f} | {train[name] / base_t:.2f}x |"
            )


def plane_texture(x: torch.Tensor) -> torch.Tensor:
    """The far plane's texture along image columns."""
    return 0.25 + 0.2 * torch.sin(0.6 * x)


def source_position(K: torch.Tensor, H: int, W: int, Z: float, t: tuple[float, float, float]) -> torch.Tensor:
    """Where each target pixel sees a fronto-parallel surface at depth ``Z`` after the translation ``t``: (2, H, W)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    f, cx, cy = K[0, 0, 0], K[0, 0, 2], K[0, 1, 2]
    return torch.stack((cx + ((u - cx) * (Z + t[2]) - f * t[0]) / Z, cy + ((v - cy) * (Z + t[2]) - f * t[1]) / Z))


def accuracy_rows(scene: str, t: tuple[float, float, float], backdrop: bool) -> None:
    """Both designs on a textured plane at 10 m behind a square at 4 m, optionally with a backdrop at 80 m above.

    Prints the mean error on the plane against its analytic image, the share of the square's inner pixels into which
    the plane bleeds, and the share of the inner image that is covered.
    """
    H, W, f = 48, 64, 50.0
    K = torch.tensor([[[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]]])
    depth = torch.full((1, 1, H, W), 10.0)
    if backdrop:
        depth[..., :8, :] = 80.0
    depth[..., 20:30, 24:36] = 4.0
    src = torch.where(depth[0, 0] == 4.0, 1.0, plane_texture(torch.arange(W, dtype=torch.float32)))[None, None]
    T = torch.eye(4)[None].clone()
    T[0, :3, 3] = torch.tensor(t)
    us, vs = source_position(K, H, W, 10.0, t)
    plane = (vs >= 12) & (vs <= H - 3) & (us >= 2) & (us <= W - 3)
    plane &= ((us < 20) | (us > 40)) & ((vs < 16) | (vs > 34))  # away from the square in both views
    uq, vq = source_position(K, H, W, 4.0, t)
    square = (uq >= 25) & (uq <= 34) & (vq >= 21) & (vq <= 28)  # the square's inner pixels
    inner = torch.zeros(H, W, dtype=torch.bool)
    inner[4:-4, 4:-4] = True
    for name, warp in [("forward_warp (z-buffer + sampling)", forward_warp), ("softmax splatting", softmax_splat)]:
        warped, valid = warp(src, depth, T, K)
        w, ok = warped[0, 0], valid[0, 0] > 0
        err = (w - plane_texture(us))[plane & ok].abs().mean().item()
        bleed = ((w - 1.0).abs() > 0.01)[square & ok].float().mean().item()
        covered = ok[inner].float().mean().item()
        print(f"| {scene} | {name} | {err:.4f} | {100 * bleed:.1f}% | {100 * covered:.1f}% |")


def accuracy_table() -> None:
    print("| scene | design | mean abs error on the plane | plane bleeding into the square | inner pixels covered |")
    print("|---|---|---:|---:|---:|")
    accuracy_rows("sideways 0.37 m", (-0.37, 0.0, 0.0), backdrop=False)
    accuracy_rows("sideways, backdrop at 80 m", (-0.37, 0.0, 0.0), backdrop=True)
    accuracy_rows("2 m forward (square x2, plane x1.25)", (0.0, 0.0, -2.0), backdrop=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=whole_number(1), default=torch.get_num_threads(), help="torch CPU threads")
    parser.add_argument("--repeats", type=whole_number(1), default=10, help="interleaved timing rounds")
    args = parser.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    clock = "thread CPU time" if args.threads == 1 else "wall time"
    print(f"torch {torch.__version__}, {args.threads} CPU thread(s) ({clock}), batch 1, float32\n")
    timing_table(args.repeats)
    print()
    accuracy_table()


if __name__ == "__main__":
    main()
