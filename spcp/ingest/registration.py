"""Rigid alignment of a capture's post cloud onto its pre cloud (issue 21).

The paper assumes the part does not move between the two captures (its Assumption 1). On a
real rig it does: the part is taken out to be sprayed and put back, or the camera is bumped.
:func:`register_clouds` finds the rigid motion ``p_pre = R p_post + t`` by Gauss-Newton
iterations over nearest-neighbour correspondences (ICP), with three kinds of residual:

- **surface**: point-to-plane distance of every post point to the pre surface (Chen and
  Medioni's ICP). Paint changes the color, not the shape, so every point counts.
- **outline**: where the surface leaves a motion free (a flat plate fixes only its normal
  translation and two tilts; a cylinder leaves its axis), the cloud's outline does the rest:
  post boundary points against the pre outline, measured along the outline's in-plane normal
  (point-to-line). The outline of a plate is its physical edge.
- **edges**: a flat part seen on a camera's pixel grid whose outline is made of long straight
  edges (a plate) has them fitted, each to the pixels that saw it and the ones that did not
  (:mod:`spcp.ingest.edges`: a fraction of a pixel where the grid's steps along the edge pin
  it; an averaged cloud's pixels count with those seen in too few of its frames to be kept,
  :attr:`spcp.ingest.clouds.Cloud.fringe_m`); once the surface has seen such a part move, its free directions (the spin about its
  normal, the in-plane position) are taken from the post edges against the pre edges
  (:func:`spcp.ingest.edges.edge_motion`) instead of the outline's points.
- **color**: also only in those free directions, the luminance of post points that the spray
  cannot have reached against the pre cloud's luminance and its gradient in the tangent plane
  (the color term of Park, Zhou and Koltun's colored ICP, 2017), so that a textured surface is
  registered even where its shape is flat. The painted region never enters.

Correspondences are projective where the clouds lie in front of the camera: each post point
is paired with the pre point nearest along the camera's rays (x/z, y/z), which carry no depth
noise. (The nearest neighbour in 3-D is picked for its noise: on a plate tilted 9 deg to the
rays it sits 0.15 sigma nearer, enough to fake a 60 um offset.)

The surface decides every direction it fixes; outline and color decide only the rest, because
an occluding contour (the silhouette of a curved part) slides over the surface when the part
turns and would bias what the surface already knows. Which directions the surface fixes is
read off its 6x6 information matrix (rotations scaled by the cloud's radius) computed with
normals at the scale of the part's shape (:func:`spcp.ingest.local_fits.shape_normals`): a
direction whose information is below :data:`spcp.ingest.icp.FREE_SHAPE` of the largest is
free. Normals that followed the noise would make a flat plate's in-plane motion look fixed
by the noise's texture.

The result keeps the identity when the motion is below noise: ``R = I, t = 0`` and
:attr:`Registration.applied` False, unless

- the estimate's part in the directions the surface fixes, weighed by the surface's
  information at the alignment found, has a chi-square above the 1e-4 tail
  (:data:`CHI2_1E4`), or
- in the free directions, the estimate is significant against a jackknife over 16 angular
  sectors of the outline (Hotelling's T^2, 1e-3 tail) *and* moves some point by more than
  :data:`FREE_RESOLUTION` point spacings: an outline sampled on a pixel grid is quantized by
  the grid, coherently along each edge, so below that an in-plane slide cannot be told from
  two samplings of one plate. Once the surface has seen the part move, the free part is
  applied above :data:`MOVED_RESOLUTION` spacings (and kept as it was below).

With the plate's edges (the surface saw the part move, and both clouds have straight edges
on a pixel grid) the free part is applied whatever its size, with the edges' covariance as
its uncertainty: on the booth's real-rig plates the spin is then known to a median 0.02 deg
and the in-plane position to 0.02 mm (docs/capture-format.md). Without them (a pure in-plane
slide the surface did not see, a resampled cloud, a curved outline) the outline's estimate
decides as above, and a plate's in-plane position is known only as well as its outline
resolves it (about a point spacing; the calibration's aim shift takes up what is left). So a
capture that did not move (the booth's own captures) is left exactly as it was: the edges are
asked only once the surface has seen motion.

It refuses (:class:`InputError`) an alignment it cannot trust: less than
:data:`MIN_OVERLAP` of the post points near the pre surface, a residual above
:data:`MAX_RESIDUAL_SIGMAS` times the clouds' own depth noise, no convergence, or a motion
beyond :data:`MAX_ROTATION_DEG` / :data:`MAX_TRANSLATION_M` (a local alignment is not made
for those). Before refusing, a global start from FPFH features and RANSAC (open3d's
registration pipeline) is tried once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.lazy_open3d import import_open3d
from spcp.ingest.clouds import Cloud
from spcp.ingest.edges import Edge, EdgeMotion, edge_motion, plate_edges
from spcp.ingest.icp import (JACKKNIFE_SECTORS, Target, free_basis, free_jackknife,
                             hotelling_limit, iterate, terms, transform)
from spcp.ingest.local_fits import NEIGHBOURS, linear_luminance, outline, shape_normals, \
    surface_noise_m
from spcp.ingest.normals import estimate_normals
from spcp.physics.rigid import rodrigues, rotation_angle_deg, rotation_vector
from spcp.physics.spacing import point_spacing_m

#: at most this many post points enter the iterations (a fixed, seeded subsample above it)
MAX_SOURCE_POINTS = 30_000
#: chi-square tail of "significant": 1e-4, for 1..6 constrained directions
CHI2_1E4 = (15.14, 18.42, 21.11, 23.51, 25.74, 27.86)
#: and a free-direction motion must move some point by more than this many point spacings:
#: a pixel grid parallel to a plate's edges samples each edge at one inset, two captures'
#: insets differ by up to a spacing along each in-plane axis, coherently (no jackknife sees
#: that), and a step of the grid along an edge turns it by up to a spacing over its length:
#: unmoved booth plates showed up to 1.55 spacings (500 to 6,000 points, seeds 0-1)
FREE_RESOLUTION = 2.0
#: once the surface has seen the part move, the free part is applied above this many spacings
#: (chosen on booth group A's real-rig captures, seed 0: in-plane error median 0.29 mm with
#: 0.5 against 0.46 mm with 1.0 at 6,000 points, 1.12 against 1.05 mm at 1,500)
MOVED_RESOLUTION = 0.5
#: refusal thresholds
MIN_OVERLAP = 0.5
MAX_RESIDUAL_SIGMAS = 3.0
MAX_ROTATION_DEG = 10.0
MAX_TRANSLATION_M = 0.03


def _num(v) -> float:
    return float("nan") if v is None else float(v)


@dataclass(frozen=True)
class Registration:
    """Rigid motion of the post cloud onto the pre cloud: ``p_pre = rotation @ p_post +
    translation_m``.

    Attributes:
        rotation: (3, 3) applied rotation (identity when not applied).
        translation_m: (3,) applied translation, m.
        applied: False when the estimate was below noise and the identity was kept.
        estimate_rotation, estimate_translation_m: what the alignment found, applied or not.
        residual_m: robust RMS point-to-plane distance after alignment (Tukey inliers), m.
        residual_before_m: the same at the identity, m.
        noise_m: the clouds' own depth noise (local plane fits of pre and post combined), m.
        overlap: fraction of post points with a pre point within the final correspondence
            distance after alignment.
        surface_dof: how many of the 6 directions the surface fixes (a plate 3, the lure 6).
        free_dof_fixed: how many of the others the outline and color fixed.
        significance: chi-square of the surface's estimate (against its 1e-4 tail
            ``CHI2_1E4[surface_dof - 1]``); free_motion_m: the largest point displacement of
            the free directions' part of the estimate, m; free_sd_m: its standard deviation
            (the largest, at one cloud radius; from a jackknife of the outline, or from the
            edges' fits when ``edge_pairs``), m; free_significance: Hotelling's T^2 of that
            part against that covariance.
        outline_points: post boundary points used; color_points: post points used for color.
        iterations: Gauss-Newton iterations over all correspondence levels.
        method: ``"local"`` (from the identity) or ``"fpfh"`` (global start, then local).
        warnings: what the report should say.
        edge_pairs: straight edges matched between the clouds whose fits
            (:mod:`spcp.ingest.edges`) gave the free directions (0: outline and color did).
    """

    rotation: np.ndarray
    translation_m: np.ndarray
    applied: bool
    estimate_rotation: np.ndarray
    estimate_translation_m: np.ndarray
    residual_m: float
    residual_before_m: float
    noise_m: float
    overlap: float
    surface_dof: int
    free_dof_fixed: int
    significance: float
    free_motion_m: float
    free_sd_m: float
    free_significance: float
    outline_points: int
    color_points: int
    iterations: int
    method: str = "local"
    warnings: tuple[str, ...] = field(default_factory=tuple)
    edge_pairs: int = 0

    @property
    def rotation_deg(self) -> float:
        """Angle of the applied rotation, degrees."""
        return rotation_angle_deg(self.rotation)

    @property
    def estimate_rotation_deg(self) -> float:
        return rotation_angle_deg(self.estimate_rotation)

    def apply(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 3) post points in the pre cloud's frame."""
        if not self.applied:
            return np.asarray(points_m, dtype=np.float64)
        return np.asarray(points_m, dtype=np.float64) @ self.rotation.T + self.translation_m

    def to_dict(self) -> dict:
        return {"applied": bool(self.applied),
                "rotation": np.asarray(self.rotation).tolist(),
                "translation_m": [float(x) for x in self.translation_m],
                "rotation_deg": self.rotation_deg,
                "estimate_rotation": np.asarray(self.estimate_rotation).tolist(),
                "estimate_translation_m": [float(x) for x in self.estimate_translation_m],
                "estimate_rotation_deg": self.estimate_rotation_deg,
                "residual_m": float(self.residual_m),
                "residual_before_m": float(self.residual_before_m),
                "noise_m": float(self.noise_m), "overlap": float(self.overlap),
                "surface_dof": int(self.surface_dof), "free_dof_fixed": int(self.free_dof_fixed),
                "significance": float(self.significance),
                "free_motion_m": float(self.free_motion_m),
                "free_sd_m": float(self.free_sd_m),
                "free_significance": float(self.free_significance),
                "outline_points": int(self.outline_points),
                "color_points": int(self.color_points), "iterations": int(self.iterations),
                "method": self.method, "warnings": list(self.warnings),
                "edge_pairs": int(self.edge_pairs)}

    @classmethod
    def from_dict(cls, d: dict) -> "Registration":
        return cls(rotation=np.asarray(d["rotation"], dtype=np.float64),
                   translation_m=np.asarray(d["translation_m"], dtype=np.float64),
                   applied=bool(d["applied"]),
                   estimate_rotation=np.asarray(d["estimate_rotation"], dtype=np.float64),
                   estimate_translation_m=np.asarray(d["estimate_translation_m"],
                                                     dtype=np.float64),
                   residual_m=_num(d["residual_m"]),
                   residual_before_m=_num(d["residual_before_m"]),
                   noise_m=_num(d["noise_m"]), overlap=_num(d["overlap"]),
                   surface_dof=int(d["surface_dof"]), free_dof_fixed=int(d["free_dof_fixed"]),
                   significance=_num(d["significance"]),
                   free_motion_m=_num(d["free_motion_m"]),
                   free_sd_m=_num(d["free_sd_m"]),
                   free_significance=_num(d["free_significance"]),
                   outline_points=int(d["outline_points"]),
                   color_points=int(d["color_points"]), iterations=int(d["iterations"]),
                   method=str(d.get("method", "local")),
                   warnings=tuple(d.get("warnings", ())),
                   edge_pairs=int(d.get("edge_pairs", 0)))


def identity(noise_m: float = float("nan"), warnings: tuple[str, ...] = ()) -> Registration:
    """The registration of a capture that was not registered (``register="none"``)."""
    eye, zero = np.eye(3), np.zeros(3)
    return Registration(eye, zero, False, eye, zero, float("nan"), float("nan"), noise_m,
                        float("nan"), 0, 0, 0.0, 0.0, float("nan"), 0.0, 0, 0, 0, "none",
                        warnings)



def _fpfh_start(pre: Cloud, post: Cloud, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A global first guess: FPFH features matched by RANSAC (open3d's pipeline), seeded."""
    o3d = import_open3d()
    reg = o3d.pipelines.registration

    def prepared(points):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
        pc = pc.voxel_down_sample(voxel_m)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_m, max_nn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        feat = reg.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_m, max_nn=100))
        return pc, feat

    src, fs = prepared(post.points_m)
    tgt, ft = prepared(pre.points_m)
    o3d.utility.random.seed(0)
    dist = 1.5 * voxel_m
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, fs, ft, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    t = np.asarray(res.transformation, dtype=np.float64)
    return t[:3, :3].copy(), t[:3, 3].copy()


def register_clouds(pre: Cloud, post: Cloud, *, pre_free: np.ndarray | None = None,
                    pre_normals: np.ndarray | None = None, use_color: bool = True,
                    source: str | None = None) -> Registration:
    """Align the post cloud onto the pre cloud (rigid), keeping the identity below noise.

    Args:
        pre: the cloud before spraying (the target; the trajectory's frame).
        post: the cloud after spraying (moved onto ``pre``).
        pre_free: (N,) bool, pre points the spray cannot have reached (their color may enter);
            None: every point (a cloud pair without spraying).
        pre_normals: (N, 3) unit normals of ``pre`` if already estimated.
        use_color: let the unreached points' luminance fix what shape and outline leave free.
        source: what refusals name (the capture's post cloud file).

    Returns:
        The :class:`Registration`.

    Raises:
        InputError: naming ``source``: the alignment cannot be trusted (see the module).
    """
    if len(pre) < NEIGHBOURS + 1 or len(post) < NEIGHBOURS + 1:
        raise InputError(source, f"registration: too few points ({len(pre)} pre, {len(post)} "
                                 f"post)")
    spacing = max(point_spacing_m(pre.points_m), point_spacing_m(post.points_m))
    pre_normals = estimate_normals(pre.points_m) if pre_normals is None else pre_normals
    noise = math.hypot(surface_noise_m(pre.points_m), surface_noise_m(post.points_m))
    # noiseless clouds (synthetic ones) still get a noise: a thousandth of their spacing
    noise = max(noise, 1e-3 * spacing) if np.isfinite(noise) else spacing
    prob = Target(pre, pre_normals, shape_normals(pre.points_m, spacing), pre_free)
    src_all = post.points_m
    pick = np.arange(len(src_all))
    if len(src_all) > MAX_SOURCE_POINTS:
        pick = np.sort(np.random.default_rng(0).choice(len(src_all), MAX_SOURCE_POINTS,
                                                       replace=False))
    edge_mask, _ = outline(src_all, shape_normals(src_all, spacing))
    src = src_all[pick]
    src_edge = np.flatnonzero(edge_mask[pick])
    src_lum = linear_luminance(post.colors[pick])
    center = src.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((src - center) ** 2, axis=1))))
    scale = np.array([radius] * 3 + [1.0] * 3)
    floors = (max(1e-6, 0.05 * noise), max(1e-6, 0.05 * spacing), 1e-4)
    d_final = max(3.0 * spacing, 6.0 * noise)
    levels = []
    d = max(8.0 * spacing, 0.01)
    while d > d_final:
        levels.append(d)
        d /= 2.0
    levels.append(d_final)
    color = use_color and prob.textured and int(prob.free.sum()) > 50
    setup = _Setup(prob, src, src_edge, src_lum, floors, color, scale, noise, spacing, d_final)
    edges: dict[str, list[Edge] | None] = {}

    def attempt(rot0, trans0, method):
        rot, trans, iters, conv, basis = iterate(prob, src, src_edge, src_lum, rot0, trans0,
                                                  levels, floors, color, scale,
                                                  tol_m=5e-3 * spacing)
        reg = _assess(setup, rot, trans, iters, conv, method, basis)
        if not _moved_flat(reg):
            return reg
        # a flat part that moved: its straight edges, if it has them, fix the spin and the
        # in-plane position far better than the outline's points (spcp.ingest.edges)
        if not edges:
            edges["pre"] = plate_edges(pre.points_m, fringe_m=pre.fringe_m)
            edges["post"] = plate_edges(post.points_m, fringe_m=post.fringe_m) \
                if edges["pre"] else None
        pre_e, post_e = edges["pre"], edges["post"]
        if not pre_e or not post_e:
            return reg
        found = edge_motion(pre_e, post_e, rot, trans, src.mean(axis=0), scale, basis[1])
        if found is None:
            return reg
        return _assess(setup, found.rotation, found.translation_m, iters, conv, method, basis,
                       found)

    reg = attempt(np.eye(3), np.zeros(3), "local")
    if _refusal(reg) is not None:
        try:
            rot0, trans0 = _fpfh_start(pre, post, voxel_m=max(2.0 * spacing, 1e-3))
            alt = attempt(rot0, trans0, "fpfh")
        except RuntimeError:
            alt = reg
        if _refusal(alt) is None or alt.overlap > reg.overlap:
            reg = alt
    problem = _refusal(reg)
    if problem is not None:
        raise InputError(source, f"registration of post onto pre is not trustworthy: {problem} "
                                 f"(if the part did not move, register='none' skips it)")
    return reg


@dataclass(frozen=True)
class _Setup:
    prob: Target
    src: np.ndarray
    src_edge: np.ndarray
    src_lum: np.ndarray
    floors: tuple[float, float, float]
    color: bool
    scale: np.ndarray
    noise: float
    spacing: float
    d_final: float


def _moved_flat(reg: Registration) -> bool:
    """Whether the surface of a flat part (3 directions fixed) saw it move."""
    return (reg.surface_dof == 3 and "did not converge" not in reg.warnings
            and reg.significance > CHI2_1E4[2])


def _assess(st: _Setup, rot: np.ndarray, trans: np.ndarray, iters: int, converged: bool,
            method: str, basis: tuple[np.ndarray, np.ndarray],
            edges: EdgeMotion | None = None) -> Registration:
    """Residuals, overlap, the identity decision and warnings of a finished alignment
    (``edges``: its free part came from the plate's edges, with their covariance)."""
    moved = transform(st.src, rot, trans)
    surface, others, ok = terms(st.prob, moved, st.src_edge, st.src_lum, st.d_final,
                                 st.floors, st.color)
    before, _, _ = terms(st.prob, st.src, st.src_edge, st.src_lum, st.d_final, st.floors,
                          st.color)
    overlap = float(ok.mean()) if len(ok) else 0.0
    if not converged:
        return _unconverged(rot, trans, surface, st.noise, overlap, iters, method)
    uc, uf = basis
    # significance: the estimate's part in the directions the surface fixes, against the
    # surface's information at the alignment found (where the residuals are noise; at the
    # identity a moved part's residuals would all be outliers to the robust weights)
    n_c = uc.shape[1]
    center = st.src.mean(axis=0)
    x = np.concatenate([rotation_vector(rot), rot @ center + trans - center]) * st.scale
    xc = uc @ (uc.T @ x) if n_c else np.zeros(6)
    chi2 = 0.0
    if n_c:
        hs = surface.h / np.outer(st.scale, st.scale)
        a = uc.T @ x
        chi2 = float(a @ (uc.T @ hs @ uc) @ a)
    free_motion, free_sd, free_t2 = 0.0, float("nan"), 0.0
    olist = list(others.values())
    free = uf if edges is not None else free_basis(olist, st.scale, basis)
    fixed = free.shape[1]
    significant = n_c > 0 and chi2 > CHI2_1E4[n_c - 1]
    free_sig = False
    floor = 0.0
    if uf.shape[1]:
        d_free = (x - xc) / st.scale
        disp = np.cross(d_free[:3], st.src - center) + d_free[3:]
        free_motion = float(np.max(np.linalg.norm(disp, axis=1)))
        cov = edges.cov if edges is not None else free_jackknife(olist, st.scale, free)
        # the outline's quantization: an in-plane motion below FREE_RESOLUTION spacings is
        # no motion when nothing else moved; once the surface has seen the part move, the
        # outline's estimate is used above MOVED_RESOLUTION spacings (the edges' at any size)
        floor = (FREE_RESOLUTION if not significant else MOVED_RESOLUTION) * st.spacing \
            * _outline_share(others, free, st.scale)
        if cov is not None:
            b = free.T @ x
            free_sd = float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
            free_t2 = float(b @ np.linalg.lstsq(cov, b, rcond=None)[0])
            free_sig = (free_t2 > hotelling_limit(fixed, JACKKNIFE_SECTORS)
                        and free_motion > floor)
            if edges is not None:
                # the surface saw the part move: the edges' estimate is the best there is
                free_sig, floor = significant, 0.0
    applied = bool(significant or free_sig)
    warnings = []
    if uf.shape[1] and fixed < uf.shape[1]:
        warnings.append(f"{uf.shape[1] - fixed} of 6 directions fixed neither by the surface "
                        f"nor by its outline or color: kept as they were")
    if significant and fixed and not free_sig:
        warnings.append(f"in-plane motion ({1e3 * free_motion:.2f} mm at most) below what the "
                        f"outline resolves ({1e3 * floor:.2f} mm): kept as it was (the "
                        f"calibration's aim shift takes it)")
    elif fixed and free_sig and np.isfinite(free_sd) and free_sd > 0.3e-3:
        warnings.append(f"the in-plane position is known to +-{1e3 * free_sd:.2f} mm only "
                        f"(from the {'edges' if edges is not None else 'outline'}; the "
                        f"calibration's aim shift takes the rest)")
    eye, zero = np.eye(3), np.zeros(3)
    whole = applied and (significant or not uf.shape[1]) and (free_sig or not fixed)
    r_app, t_app = (rot, trans) if whole else (eye, zero)
    if applied and not whole:
        # only one part moved: the surface's (the in-plane part below resolution) or the
        # outline's (a pure slide)
        part = xc if significant else x - xc
        r_app = rodrigues(part[:3] / st.scale[:3])
        t_app = center - r_app @ center + part[3:]
    return Registration(rotation=r_app, translation_m=t_app, applied=applied,
                        estimate_rotation=rot, estimate_translation_m=trans,
                        residual_m=surface.rms(), residual_before_m=before.rms(),
                        noise_m=float(st.noise), overlap=overlap, surface_dof=int(uc.shape[1]),
                        free_dof_fixed=int(fixed), significance=chi2,
                        free_motion_m=free_motion, free_sd_m=free_sd,
                        free_significance=free_t2,
                        outline_points=int(others["outline"].n) if "outline" in others else 0,
                        color_points=int(others["color"].n) if "color" in others else 0,
                        iterations=int(iters), method=method, warnings=tuple(warnings),
                        edge_pairs=edges.pairs if edges is not None else 0)


def _outline_share(others: dict, free: np.ndarray, scale: np.ndarray) -> float:
    """The outline's share of the free directions' information (the rest is color's): the
    quantization floor :data:`FREE_RESOLUTION` concerns what the outline fixes, not a texture."""
    if "outline" not in others or not free.shape[1]:
        return 0.0
    inv = 1.0 / scale

    def info(t) -> float:
        return float(np.trace(free.T @ (t.h * np.outer(inv, inv)) @ free))

    total = sum(info(t) for t in others.values())
    return info(others["outline"]) / total if total > 0 else 1.0


def _unconverged(rot, trans, surface, noise, overlap, iters, method) -> Registration:
    eye, zero = np.eye(3), np.zeros(3)
    return Registration(eye, zero, False, rot, trans, surface.rms(), float("nan"), float(noise),
                        overlap, 0, 0, 0.0, 0.0, float("nan"), 0.0, 0, 0, int(iters), method,
                        ("did not converge",))


def _refusal(reg: Registration) -> str | None:
    """Why an alignment cannot be trusted, or None."""
    if "did not converge" in reg.warnings:
        return f"the alignment did not converge in {reg.iterations} iterations"
    if not reg.overlap >= MIN_OVERLAP:
        return (f"only {100 * reg.overlap:.0f} % of the post points lie on the pre surface "
                f"after alignment (at least {100 * MIN_OVERLAP:.0f} % needed)")
    if not reg.residual_m <= MAX_RESIDUAL_SIGMAS * reg.noise_m:
        return (f"the aligned surfaces differ by {1e3 * reg.residual_m:.2f} mm RMS, "
                f"{reg.residual_m / reg.noise_m:.1f}x the clouds' depth noise "
                f"{1e3 * reg.noise_m:.2f} mm")
    if reg.estimate_rotation_deg > MAX_ROTATION_DEG or \
            float(np.linalg.norm(reg.estimate_translation_m)) > MAX_TRANSLATION_M:
        return (f"the motion found ({reg.estimate_rotation_deg:.1f} deg, "
                f"{1e3 * float(np.linalg.norm(reg.estimate_translation_m)):.0f} mm) is beyond "
                f"what a local alignment is made for ({MAX_ROTATION_DEG:g} deg, "
                f"{1e3 * MAX_TRANSLATION_M:g} mm)")
    return None
