"""Warps: the forward rendering of the ego-motion compensation, the backward warp of the object-motion
compensation, and the rigid flow of a static scene.

``forward_warp`` is the paper's ``F_fwd`` (eq. 1; Lee et al. 2021): source pixels are lifted with their depth,
moved by the camera motion and splatted into the target view, nearer points hiding farther ones. It is built as
"z-buffer splat of depth, then backward sampling" (``docs/geometry.md`` explains the choice):

1. every source pixel is moved into the target camera and its new depth is splatted to the nearest target pixel
   with a hard z-buffer (``scatter_reduce(..., "amin")``), which keeps the nearest surface; one-pixel cracks
   between splatted points (a magnified surface) are filled; target pixels that nothing lands on are holes;
2. each covered target pixel is lifted with the splatted depth, moved back into the source camera and ``src`` is
   sampled there bilinearly.

Only one channel (depth) is splatted, so the cost over a ``C``-channel map is one ``grid_sample``, as for
``backward_warp``. Step 2 samples ``src`` at the true correspondence wherever the depth is locally constant
(elsewhere the splatted depth is that of a point up to half a pixel away). The result is differentiable with respect
to ``src`` (sampling), ``depth`` and the pose: the splatted depth is the winning point's transformed depth, gathered,
and the pose also enters the back-transform. Lee et al.'s code detaches both; we do not.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from filterkit.geometry.camera import backproject, pixel_grid, project
from filterkit.geometry.shapes import check_same, check_shape


def _affine_in_pixels(P: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """``P @ [u, v, 1]`` at every pixel of an ``H x W`` image, by broadcasting, without materialising the grid.

    Args:
        P: ``(B, k, 3)`` matrices.

    Returns:
        ``(B, k, H, W)``.
    """
    u = torch.arange(W, dtype=P.dtype, device=P.device)
    v = torch.arange(H, dtype=P.dtype, device=P.device).view(H, 1)
    cols = P[..., None, None]  # (B, k, 3, 1, 1)
    return torch.addcmul(torch.addcmul(cols[:, :, 2], v, cols[:, :, 1]), u, cols[:, :, 0])


def _grid_coords(H: int, W: int, like: torch.Tensor) -> torch.Tensor:
    """Matrix from pixel coordinates to ``grid_sample``'s ``[-1, 1]`` coordinates with ``align_corners=False``.

    It maps the image's pixel area ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` onto ``[-1, 1]^2``, so a sample is inside
    the image exactly when both its grid coordinates are in ``[-1, 1]``.
    """
    return like.new_tensor([[2.0 / W, 0.0, 1.0 / W - 1.0], [0.0, 2.0 / H, 1.0 / H - 1.0], [0.0, 0.0, 1.0]])


# When gradients are needed, a z-buffer entry is a key (float32 bits of the depth << 32) | source pixel index: for
# positive depths the bits order like the depths, so the smallest key is the nearest point (ties going to the lowest
# index) and names the point whose depth to gather. _EMPTY carries the bits of +inf, above every finite depth, and
# index 0, a valid index. Without gradients the entry is the depth itself, inf when empty.
_EMPTY = 0x7F800000 << 32
_LOW_BITS = 0xFFFFFFFF


def _zbuffer(depth: torch.Tensor, M: torch.Tensor, e: torch.Tensor, min_depth: float) -> tuple[torch.Tensor, ...]:
    """Hard z-buffer of the source points seen from the target camera.

    Each source pixel's point has homogeneous target pixel ``h = depth * M [u, v, 1] + e`` (``M = K R K^-1``,
    ``e = K t``) and depth ``z = h_z``; it is splatted to the nearest target pixel, where the nearest point wins
    (``scatter_reduce(..., "amin")``).

    Returns:
        ``z`` ``(B, 1, H, W)``, every source point's depth in the target camera, and the z-buffer
        ``(B, H + 2, W + 2)`` with an empty one-pixel ring around the image: keys (``int64``, see above) if ``z``
        requires a gradient, else depths.
    """
    B, _, H, W = depth.shape
    z = torch.addcmul(e[:, 2:, :, None], _affine_in_pixels(M[:, 2:], H, W), depth)
    with torch.no_grad():  # the target pixel, rounded, so without gradient; in place to save memory traffic
        # Pixels are counted from the top-left of the ring, and rounding is floor(x + 0.5): the shift S adds 1.5 to
        # both coordinates. Clamping then sends points that land off the image onto the ring, emptied afterwards.
        S = M.new_tensor([[1.0, 0.0, 1.5], [0.0, 1.0, 1.5]])
        uv = torch.addcmul((S @ e)[..., None], _affine_in_pixels(S @ M, H, W), depth)
        uv.div_(z)  # where z <= min_depth this may be inf or nan: those points are dropped below
        uv.nan_to_num_(0.0, W + 1, 0.0)  # as a depth that is not finite leaves them: onto the ring, then dropped
        uv[:, 0].clamp_(0, W + 1)
        uv[:, 1].clamp_(0, H + 1)
        uv.floor_()  # before the sum: whole numbers stay exact in float32 up to 2^24, a fraction beside 2^20 does not
        target = torch.add(uv[:, 0], uv[:, 1], alpha=W + 2).view(B, H * W).long()
        # behind or at either camera (a depth of 0: none measured), or not finite (NaN compares false)
        dropped = ~((z > min_depth) & (depth > min_depth) & z.isfinite())
        target.masked_fill_(dropped.view(B, H * W), 0)  # onto the ring's corner
        if z.requires_grad:
            depth_bits = z.view(B, H * W).float().view(torch.int32).long()
            entry, empty = torch.add(torch.arange(H * W, device=z.device), depth_bits, alpha=1 << 32), _EMPTY
        else:
            entry, empty = z.view(B, H * W), torch.inf
        zbuf = entry.new_full((B, (H + 2) * (W + 2)), empty).scatter_reduce_(1, target, entry, reduce="amin")
        zbuf = zbuf.view(B, H + 2, W + 2)
        for ring in (zbuf[:, 0], zbuf[:, -1], zbuf[:, :, 0], zbuf[:, :, -1]):
            ring.fill_(empty)
    return z, zbuf


def _depths(zbuf: torch.Tensor) -> torch.Tensor:
    """The depths of a z-buffer (see :func:`_zbuffer`), ``inf`` where empty."""
    return (zbuf >> 32).to(torch.int32).view(torch.float32) if zbuf.dtype == torch.long else zbuf


def _fill_cracks(zbuf: torch.Tensor, tolerance: float = 0.05, passes: int = 3) -> torch.Tensor:
    """Fill the one-pixel cracks of a z-buffer with the nearest of their 8 neighbours.

    Where the camera moves towards a surface, its image is magnified and neighbouring source points land up to two
    pixels apart, leaving cracks between them that are empty or hold a farther point which the surface should hide.
    A pixel is such a crack if its two opposite neighbours (left and right, or above and below), or all four diagonal
    ones, are nearer than it by more than ``tolerance`` (relative; an empty pixel is infinitely far). A
    disocclusion two or more pixels wide is bordered on one side only and stays a hole (a corner of such a hole has
    one nearer diagonal pair, not two); a far surface seen through a one-pixel gap is closed over. A crack takes the
    nearest point among its 8 neighbours, the z-buffer's own rule. On the image's outermost pixels only the pair
    along the border can find a crack (the empty ring lies beyond them).

    Where a crack row crosses a crack column that is slanted (the road under forward motion, whose magnification
    grows row by row; any rotation), the crossing pixels have no filled opposite pair until the cracks beside them
    are filled: later passes close them (three leave no hole on a road seen 1.5 m high at 128x256, 1 m forward and
    up to 2 degrees of yaw; one left 2% of it open). A disocclusion, which the first pass leaves as it is, the later
    ones do too. A pass costs a tenth of the warp at 512x1024.

    Args:
        zbuf: ``(B, H + 2, W + 2)`` z-buffer with an empty one-pixel ring (see :func:`_zbuffer`); filled in place.
        tolerance: relative depth difference below which neighbours are on the same surface.
        passes: how often the cracks are looked for, each pass in the z-buffer the one before it filled.

    Returns:
        ``(B, H, W)`` z-buffer of the image, cracks filled.
    """
    c = slice(1, -1)
    m = torch.maximum
    for _ in range(passes):
        depth = _depths(zbuf)
        near = depth * (1 + tolerance)  # a neighbour is nearer when this is below the pixel's depth
        pairs = torch.minimum(
            torch.minimum(m(near[:, c, :-2], near[:, c, 2:]), m(near[:, :-2, c], near[:, 2:, c])),
            m(m(near[:, :-2, :-2], near[:, 2:, 2:]), m(near[:, :-2, 2:], near[:, 2:, :-2])),
        )
        crack = pairs < depth[:, c, c]
        rows = torch.minimum(torch.minimum(zbuf[..., :-2], zbuf[..., 1:-1]), zbuf[..., 2:])  # 3x3 minimum, separably
        nearest = torch.minimum(torch.minimum(rows[:, :-2], rows[:, 1:-1]), rows[:, 2:])
        zbuf[:, c, c] = torch.where(crack, nearest, zbuf[:, c, c])
    return zbuf[:, c, c]


def forward_warp(
    src: torch.Tensor,
    depth: torch.Tensor,
    T_src_to_tgt: torch.Tensor,
    K: torch.Tensor,
    *,
    fill_cracks: bool = True,
    min_depth: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render ``src`` as the target camera sees it, given the source depth and the camera motion (forward warp).

    Implements ``F_fwd(I_{t-1}, D_{t-1}, T_{t-1 -> t}, K)`` of the paper (eq. 1) for images and for feature
    maps of any channel count and stride (with ``K`` scaled to that stride, :func:`scale_intrinsics`).
    Occlusions are resolved by a hard z-buffer: where several source points land on one target pixel, the nearest
    wins. Pixels nothing lands on (disocclusions, the image border) are holes: ``valid = 0`` and ``warped = 0``.

    Args:
        src: ``(B, C, H, W)`` image or features in the source view.
        depth: ``(B, 1, H, W)`` depth of the source view, metres.
        T_src_to_tgt: ``(B, 4, 4)`` pose mapping source-camera to target-camera coordinates.
        K: ``(B, 3, 3)`` intrinsics of ``src`` (both views share them).
        fill_cracks: fill the one-pixel cracks that a surface magnified up to 2x leaves between its splatted points,
            empty or showing a farther surface (see :func:`_fill_cracks`); Lee et al. splat an upsampled depth map
            for the same purpose, at four times the splatting cost.
        min_depth: points closer than this to either camera are dropped.

    Returns:
        ``warped`` ``(B, C, H, W)`` and ``valid`` ``(B, 1, H, W)`` (1.0 where a source point landed and its sample
        lies in the source image, 0.0 in holes), both of ``src``'s dtype. The warp itself runs in float32, also
        under autocast: in bfloat16 the z-buffer's pixel indices would collide.

    Example:
        >>> K = torch.tensor([[[10.0, 0.0, 3.5], [0.0, 10.0, 3.5], [0.0, 0.0, 1.0]]])
        >>> src, depth, T = torch.rand(1, 3, 8, 8), torch.full((1, 1, 8, 8), 5.0), torch.eye(4)[None]
        >>> T[0, 0, 3] = -1.0  # the camera moves 1 m right, so the scene moves 10 * 1 / 5 = 2 px left
        >>> warped, valid = forward_warp(src, depth, T, K)
        >>> torch.allclose(warped[..., :6], src[..., 2:]), valid[0, 0, 0].tolist()
        (True, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    """
    B, _, H, W = check_shape("src", src, "B C H W")
    check_shape("depth", depth, "B 1 H W")
    check_shape("T_src_to_tgt", T_src_to_tgt, "B 4 4")
    check_shape("K", K, "B 3 3")
    check_same("batch size", src=B, depth=depth.shape[0], T_src_to_tgt=T_src_to_tgt.shape[0], K=K.shape[0])
    check_same("height", src=H, depth=depth.shape[2])
    check_same("width", src=W, depth=depth.shape[3])
    work = torch.promote_types(src.dtype, torch.float32)  # float32, or float64 for float64 inputs
    with torch.autocast(src.device.type, enabled=False):
        warped, valid = _forward_warp(src.to(work), depth.to(work), T_src_to_tgt.to(work), K.to(work), fill_cracks,
                                      min_depth)
    return warped.to(src.dtype), valid.to(src.dtype)


def _forward_warp(src: torch.Tensor, depth: torch.Tensor, T_src_to_tgt: torch.Tensor, K: torch.Tensor,
                  fill_cracks: bool, min_depth: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`forward_warp` on checked inputs of one dtype, float32 or float64."""
    B, _, H, W = src.shape
    R, t = T_src_to_tgt[:, :3, :3], T_src_to_tgt[:, :3, 3:]
    K_inv = torch.linalg.inv(K)

    # 1. Splat the source depth into the target view, nearest point first (hard z-buffer). With gradients, each
    #    covered target pixel takes the depth of its winning source point by a gather, through which they flow.
    z, zbuf = _zbuffer(depth, K @ R @ K_inv, K @ t, min_depth)
    zbuf = _fill_cracks(zbuf) if fill_cracks else zbuf[:, 1:-1, 1:-1]
    hit = (zbuf != (_EMPTY if z.requires_grad else torch.inf)).unsqueeze(1)
    if z.requires_grad:
        zbuf = z.view(B, H * W).gather(1, (zbuf & _LOW_BITS).view(B, H * W))
    z_tgt = torch.where(hit, zbuf.view(B, 1, H, W), 1.0)

    # 2. Lift each covered target pixel with its splatted depth, move it back to the source camera
    #    (X_src = R^T (X_tgt - t)) and sample src there, in grid_sample coordinates A = G K.
    A = _grid_coords(H, W, src) @ K
    A_R_inv = A @ R.transpose(1, 2)
    g = torch.addcmul(-(A_R_inv @ t)[..., None], _affine_in_pixels(A_R_inv @ K_inv, H, W), z_tgt)  # (B, 3, H, W)
    z_src = g[:, 2:]
    grid = g[:, :2] / z_src.clamp(min=min_depth)
    warped = F.grid_sample(src, grid.permute(0, 2, 3, 1), mode="bilinear", padding_mode="border", align_corners=False)
    with torch.no_grad():
        valid = (hit & (z_src > min_depth) & (grid.abs().amax(1, keepdim=True) <= 1.0)).to(src.dtype)
    return warped.mul_(valid), valid


def _sampling_grid(flow: torch.Tensor) -> torch.Tensor:
    """``p + flow(p)`` in ``grid_sample``'s coordinates, ``(B, 2, H, W)``, in float32 (float64 for a float64 flow);
    a sample is in the image's pixel area where both coordinates lie in ``[-1, 1]``. Call it with autocast off."""
    _, _, H, W = flow.shape
    flow = flow.to(torch.promote_types(flow.dtype, torch.float32))
    G = _grid_coords(H, W, flow)
    return torch.addcmul(_affine_in_pixels(G[None, :2], H, W), flow, G.diagonal()[:2, None, None])


def backward_warp(src: torch.Tensor, flow: torch.Tensor, mode: str = "bilinear") -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``src`` at ``p + flow(p)`` for every target pixel ``p`` (backward warp).

    The object-motion compensation of the paper (section "Structured Filter": the ego-warped features are moved by
    the residual flow with bilinear interpolation), and the warp of the TC metric (predictions of ``t - 1`` into
    ``t``, ``mode="nearest"``).

    A sample is valid when it falls in the source image's pixel area ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``;
    bilinear samples within half a pixel of the border replicate the border pixel. Invalid pixels are 0.

    Args:
        src: ``(B, C, H, W)`` float image or features; for ``mode="nearest"`` also a label map of any dtype,
            ``(B, H, W)`` or ``(B, 1, H, W)`` (e.g. ``long`` train ids).
        flow: ``(B, 2, H, W)`` displacement ``(dx, dy)`` in pixels from each target pixel to its source position.
        mode: ``"bilinear"`` or ``"nearest"`` (the nearest source pixel, exact for labels).

    Returns:
        ``warped`` of ``src``'s shape and dtype, and ``valid`` ``(B, 1, H, W)`` (1.0 or 0.0, of ``flow``'s dtype).
        The sampling positions are computed in float32, also under autocast (in bfloat16 they would be off by
        up to a pixel at 512 columns).

    Example:
        >>> labels = torch.arange(4).view(1, 1, 1, 4)
        >>> flow = torch.zeros(1, 2, 1, 4)
        >>> flow[:, 0] = 1.0
        >>> warped, valid = backward_warp(labels, flow, mode="nearest")
        >>> warped.tolist(), valid.tolist()
        ([[[[1, 2, 3, 0]]]], [[[[1.0, 1.0, 1.0, 0.0]]]])
    """
    B, _, H, W = check_shape("flow", flow, "B 2 H W")
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"mode: expected 'bilinear' or 'nearest', got {mode!r}")
    labels = src.dim() == 3
    if labels:
        src = src.unsqueeze(1)
    check_shape("src", src, "B C H W")
    check_same("batch size", src=src.shape[0], flow=B)
    check_same("height", src=src.shape[2], flow=H)
    check_same("width", src=src.shape[3], flow=W)
    if mode == "bilinear" and not src.is_floating_point():
        raise ValueError(
            f"src: bilinear backward_warp needs a floating-point tensor, got {src.dtype}; "
            "use mode='nearest' for label maps"
        )

    with torch.autocast(flow.device.type, enabled=False):
        if mode == "bilinear":  # valid where grid_sample's own coordinates lie in the pixel area
            grid = _sampling_grid(flow)
            with torch.no_grad():
                inside = grid.abs().amax(1, keepdim=True) <= 1.0
            warped = F.grid_sample(
                src.to(grid.dtype), grid.permute(0, 2, 3, 1), mode="bilinear", padding_mode="border",
                align_corners=False,
            )
            warped = (warped * inside).to(src.dtype)
        else:  # the nearest pixel floor(p + flow + 0.5), in pixels so that half a pixel goes up exactly, as the
            with torch.no_grad():  # forward warp rounds; inside where p + flow + 0.5 lies in [0, W] x [0, H]
                work = torch.promote_types(flow.dtype, torch.float32)
                shifted = flow.to(work) + 0.5
                shifted[:, 0] += torch.arange(W, dtype=work, device=flow.device)
                shifted[:, 1] += torch.arange(H, dtype=work, device=flow.device)[:, None]
                inside = ((shifted >= 0) & (shifted <= shifted.new_tensor([W, H]).view(1, 2, 1, 1))).all(1, True)
                u = shifted[:, 0].floor().clamp_(0, W - 1)
                v = shifted[:, 1].floor().clamp_(0, H - 1)
                index = torch.add(u, v, alpha=W).long().view(B, 1, H * W).expand(-1, src.shape[1], -1)
            warped = src.reshape(B, src.shape[1], H * W).gather(2, index).view_as(src).masked_fill(~inside, 0)
    return (warped.squeeze(1) if labels else warped), inside.to(flow.dtype)


def rigid_flow(depth: torch.Tensor, T: torch.Tensor, K: torch.Tensor, min_depth: float = 1e-3) -> torch.Tensor:
    """Optical flow that a static scene with this depth induces under the camera motion ``T``.

    For each pixel ``p`` of the view holding ``depth``: ``flow(p) = project(K, T backproject(p, depth)) - p``.
    With ``depth`` of the target view and ``T = T_tgt_to_src``, ``backward_warp(src, flow)`` renders the target
    view (the classic inverse warp of SfMLearner / monodepth2).

    Args:
        depth: ``(B, 1, H, W)`` depth, metres.
        T: ``(B, 4, 4)`` pose from the depth's camera to the other camera.
        K: ``(B, 3, 3)`` intrinsics.
        min_depth: depth clamp of the projection (see :func:`project`).

    Returns:
        ``(B, 2, H, W)`` flow ``(dx, dy)`` in pixels.
    """
    B, _, H, W = check_shape("depth", depth, "B 1 H W")
    check_same("batch size", depth=B, T=check_shape("T", T, "B 4 4")[0], K=check_shape("K", K, "B 3 3")[0])
    points = backproject(depth, K).reshape(B, 3, H * W)
    moved = (T[:, :3, :3] @ points + T[:, :3, 3:]).view(B, 3, H, W)
    pixels, _ = project(moved, K, min_depth)
    return pixels - pixel_grid(H, W, depth)[:2].view(1, 2, H, W)


def flow_into_warped(flow: torch.Tensor, displacement: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The flow into a frame that a forward warp has moved: ``flow(q) + displacement(q + flow(q))``.

    A pixel ``q`` of the target corresponds to ``p = q + flow(q)`` in the source frame, whose point the forward warp
    moved to ``p + displacement(p)``. So this is the flow from the target into the warped source: for the filter's
    ego warp (``displacement = rigid_flow(D_{t-1}, T_{t-1 -> t}, K)``) the residual misalignment that the residual
    flow decoder must correct (paper eq. 5: the teacher's flow from the ego-warped frame ``x^_t`` to ``x_t``), the
    true object motion only where depth and pose are exact.

    It is defined where ``p`` lies in the source and the warp moved it into the image (``valid``). Where the forward
    warp's z-buffer gave ``q + result(q)`` to a nearer point, ``p`` is occluded in the warped source; that is not
    checked here (it needs the warp's depths).

    Args:
        flow: ``(B, 2, H, W)`` flow at the target's pixels into the source frame, pixels.
        displacement: ``(B, 2, H, W)`` the warp's displacement of each source pixel, pixels.

    Returns:
        ``(B, 2, H, W)`` flow at the target's pixels into the warped source, and ``valid`` ``(B, 1, H, W)`` (1.0 or
        0.0, of ``flow``'s dtype).

    Example:
        >>> flow, displacement = torch.zeros(1, 2, 1, 3), torch.zeros(1, 2, 1, 3)
        >>> flow[:, 0] = -1.0  # the scene moved 1 px to the right
        >>> displacement[:, 0] = 1.0  # and so did the warp of the source
        >>> into, valid = flow_into_warped(flow, displacement)
        >>> into[0, 0].tolist(), valid[0, 0].tolist()  # pixel 0 came from outside the source
        ([[-1.0, 0.0, 0.0]], [[0.0, 1.0, 1.0]])
    """
    check_same("shape of displacement", flow=tuple(check_shape("flow", flow, "B 2 H W")),
               displacement=tuple(check_shape("displacement", displacement, "B 2 H W")))
    moved, came_from_source = backward_warp(displacement, flow)
    into = flow + moved
    with torch.no_grad(), torch.autocast(flow.device.type, enabled=False):
        lands_in_image = _sampling_grid(into).abs().amax(1, keepdim=True) <= 1.0
    return into, came_from_source * lands_in_image.to(came_from_source.dtype)


def resize_flow(flow: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Resizes a flow field bilinearly and rescales its vectors to pixels of the new grid.

    Up or down: a smaller grid samples the flow bilinearly at its cells' centres, without averaging over them (as
    ``F.interpolate`` does without ``antialias``), so detail finer than the new grid aliases.

    Args:
        flow: ``(B, 2, h, w)`` flow ``(dx, dy)`` in pixels of the ``h x w`` grid.
        size: ``(H, W)`` of the output grid.

    Returns:
        ``(B, 2, H, W)`` flow in pixels of the ``H x W`` grid (``dx * W / w``, ``dy * H / h``).
    """
    _, _, h, w = check_shape("flow", flow, "B 2 h w")
    if (h, w) == tuple(size):
        return flow
    scale = flow.new_tensor([size[1] / w, size[0] / h]).view(1, 2, 1, 1)
    return F.interpolate(flow, size=size, mode="bilinear", align_corners=False) * scale
