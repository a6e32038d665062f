"""Canonical (template) knee anatomy as implicit functions, with optional OA-like pathology.

Canonical frame (mm): ``x`` medial-lateral (``+x`` lateral, so the medial compartment is
``x < 0``), ``y`` anterior-posterior (``+y`` anterior), ``z`` superior-inferior (``+z`` superior,
towards the hip). In RAS world coordinates (``+x`` towards the patient's left) lateral is ``+x``
only for a *left* knee, so the phantom's knees are left knees (``conf/data/phantom.yaml``:
``knee_side: left``; a right knee's medial plate has the larger x, :mod:`kneefm.data.sides`). The origin is the centre of the joint
space, midway between the distal femur and the tibial plateau.

Bones (approximate signed distances, negative inside; see :mod:`.implicit`):

* femur ``FB``: shaft (r 14 mm) flaring into the metaphysis (62 x 42 mm), smoothly united with
  the medial and lateral condyles (ellipsoids, sagittal radii 29-30 x 22 mm; mediolateral
  width of the distal femur ~76 mm) and the trochlea (anterior ellipsoid with a trochlear
  groove cut by a vertical cylinder); the intercondylar notch (~19 mm wide, arch-shaped in
  coronal section, open posteriorly) is subtracted.
* tibia ``TB``: a bell-shaped column flaring from the shaft (30 x 28 mm) to the plateau rim
  (76 x 50 mm), plus the tuberosity; the plateau top ``z = h(x, y)`` carries a 7 degree
  posterior slope, two concave compartments and the two tibial spines (intercondylar
  eminence).

Cartilage of a structure ``S`` on bone ``B`` is the shell ``{0 < f_B(p) <= t_S(p) r_S(p)}``
where ``t_S`` is a smoothly varying thickness (1.5-3.5 mm before tapering) and ``r_S`` in
``[0, 1]`` is a smooth articular-region indicator (condyles + trochlea for ``FC``; the medial or
lateral plateau compartment for ``TCM`` / ``TCL``) that tapers the cartilage to zero at its
edges. Pathology: osteophytes (small spheres smoothly united with a bone) and cartilage
lesions (thickness multiplied by ``1 - depth * bump``; depth 1 = full-thickness defect).
With ``plate_variation="realistic"`` (:mod:`.plates`) each tibial plate also has its own thickness
factor and a wider clip, ``[1.0, 5.0]`` mm; its extent and shape vary through the subject's map.

Shapes:
    x, y, z: (...) float arrays of one shape; every field has that shape.
    osteophytes: (n, 5) rows [bone (0 = FB, 1 = TB), cx, cy, cz, radius].
    lesions: (n, 6) rows [cartilage (0 = FC, 1 = TCM, 2 = TCL), cx, cy, cz, radius, depth].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kneefm.errors import KneeFMError

from .implicit import cylinder_z, ellipse_xy, ellipsoid, smax, smin, smoothstep, sphere

CARTILAGE_CODES = {"FC": 0, "TCM": 1, "TCL": 2}
BONE_CODES = {"FB": 0, "TB": 1}
CARTILAGE_BONE = {"FC": "FB", "TCM": "TB", "TCL": "TB"}

MIN_THICKNESS_MM = 1.5
MAX_THICKNESS_MM = 3.5
#: thickness clip of TCM / TCL when a subject has per-plate thickness factors (realistic plates)
PLATE_THICKNESS_BOUNDS_MM = (1.0, 5.0)

# --- canonical dimensions (mm) ---------------------------------------------------------------
MEDIAL_CONDYLE = ((-22.0, -8.0, 26.0), (16.0, 30.0, 22.0))
LATERAL_CONDYLE = ((22.0, -7.0, 26.5), (16.0, 29.0, 22.5))
# femoral body: (centre_xy, shaft radii, metaphysis radii, flare z, falloff)
FEMUR_BODY = ((0.0, -3.0), (14.0, 14.0), (31.0, 21.0), 24.0, 45.0)
FEMUR_BODY_BOTTOM = 16.0
TROCHLEA = ((2.0, 8.0, 30.0), (27.0, 16.0, 22.0))
TROCHLEAR_GROOVE_AXIS, TROCHLEAR_GROOVE_RADIUS = (0.0, 30.5), 11.0
NOTCH_ARCH = ((0.0, 4.0), (9.5, 15.0))        # ellipse in the x-z plane: half-width 9.5, roof z 19
NOTCH_ANTERIOR_Y = 2.0

PLATEAU_RIM = ((0.0, -3.0), (38.0, 25.0))
PLATEAU_Z, PLATEAU_SLOPE_DEG = -4.0, 7.0
COMPARTMENTS = {"TCM": (-21.0, -3.0), "TCL": (21.0, -3.0)}
COMPARTMENT_DISH = (2.5, 9.0, 13.0)           # depth, sigma_x, sigma_y
COMPARTMENT_CARTILAGE_RADII = (12.5, 17.0)
SPINES = ((-5.0, 0.0, 6.5), (4.0, 0.0, 5.5))   # x, y, height (medial, lateral)
SPINE_SIGMA = (3.0, 5.0)
# tibial body: bell-shaped flare from the shaft (below) to the plateau rim (top)
TIBIA_BODY = (PLATEAU_RIM[0], (15.0, 14.0), PLATEAU_RIM[1], -4.0, -22.0)
TIBIAL_TUBEROSITY = ((3.0, 12.0, -24.0), (10.0, 7.0, 13.0))


def plateau_height(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tibial plateau top ``h(x, y)`` and its gradient ``(dh/dx, dh/dy)``.

    ``h = z0 + tan(slope) y - sum_c d exp(-q_c) + sum_s a_s exp(-q_s)`` with Gaussian
    compartment dishes (depth ``d``) and Gaussian tibial spines (heights ``a_s``);
    ``q = (x - cx)^2 / (2 sx^2) + (y - cy)^2 / (2 sy^2)``.
    """
    depth, sdx, sdy = COMPARTMENT_DISH
    slope = np.tan(np.deg2rad(PLATEAU_SLOPE_DEG))
    h = PLATEAU_Z + depth + slope * y
    gx = np.zeros_like(x)
    gy = np.full_like(y, slope)
    bumps = [(cx, cy, -depth, sdx, sdy) for cx, cy in COMPARTMENTS.values()]
    bumps += [(sx, sy, a, SPINE_SIGMA[0], SPINE_SIGMA[1]) for sx, sy, a in SPINES]
    for cx, cy, amp, sx, sy in bumps:
        dx, dy = x - cx, y - cy
        g = amp * np.exp(-(dx * dx) / (2 * sx * sx) - (dy * dy) / (2 * sy * sy))
        h = h + g
        gx = gx - g * dx / (sx * sx)
        gy = gy - g * dy / (sy * sy)
    return h, gx, gy


def _flared_column(x, y, z, center_xy, shaft_radii, flare_radii, flare_z, falloff):
    """Vertical column whose elliptic cross-section flares from ``shaft_radii`` to ``flare_radii``.

    Radii ``r(z) = r_shaft + (r_flare - r_shaft) w(z)`` with ``w = exp(-((z - flare_z) / falloff)^2)``
    on the shaft side of ``flare_z`` and ``w = 1`` beyond it (``falloff > 0``: shaft above, as the
    femur; ``falloff < 0``: shaft below, as the tibia). Distance is the 2D ellipse distance of the
    cross-section (first order; the flare slope makes it slightly larger than the true distance).
    """
    u = (z - flare_z) / falloff
    w = np.exp(-np.maximum(u, 0.0) ** 2)
    rx = shaft_radii[0] + (flare_radii[0] - shaft_radii[0]) * w
    ry = shaft_radii[1] + (flare_radii[1] - shaft_radii[1]) * w
    px, py = (x - center_xy[0]) / rx, (y - center_xy[1]) / ry
    k0 = np.sqrt(px * px + py * py)
    k1 = np.sqrt((px / rx) ** 2 + (py / ry) ** 2)
    safe = k1 > 1e-6
    return np.where(safe, k0 * (k0 - 1.0) / np.where(safe, k1, 1.0), -np.minimum(rx, ry))


def femur_template(x, y, z) -> np.ndarray:
    """Signed distance (approx.) of the canonical femur, no pathology."""
    body = _flared_column(x, y, z, *FEMUR_BODY)
    f = smax(body, FEMUR_BODY_BOTTOM - z, 6.0)
    condyles = np.minimum(ellipsoid(x, y, z, *MEDIAL_CONDYLE), ellipsoid(x, y, z, *LATERAL_CONDYLE))
    f = smin(f, condyles, 8.0)
    trochlea = smax(ellipsoid(x, y, z, *TROCHLEA),
                    -cylinder_z(x, y, TROCHLEAR_GROOVE_AXIS, TROCHLEAR_GROOVE_RADIUS), 3.0)
    f = smin(f, trochlea, 5.0)
    notch = smax(ellipse_xy(x, z, *NOTCH_ARCH), y - NOTCH_ANTERIOR_Y, 3.0)
    return smax(f, -notch, 2.5)


def tibia_template(x, y, z) -> np.ndarray:
    """Signed distance (approx.) of the canonical tibia, no pathology."""
    h, gx, gy = plateau_height(x, y)
    top = (z - h) / np.sqrt(1.0 + gx * gx + gy * gy)
    f = smax(_flared_column(x, y, z, *TIBIA_BODY), top, 2.0)
    return smin(f, ellipsoid(x, y, z, *TIBIAL_TUBEROSITY), 6.0)


def femoral_cartilage_region(x, y, z) -> np.ndarray:
    """Articular region of FC in [0, 1]: distal/posterior condyles (outside the notch) and trochlea."""
    ax = np.abs(x)
    condyles = smoothstep((32.0 - z) / 4.0) * smoothstep((ax - 9.0) / 2.5) * smoothstep((35.0 - ax) / 3.0)
    trochlea = smoothstep((y - 2.0) / 3.0) * smoothstep((46.0 - z - 0.012 * x * x) / 4.0) * smoothstep((31.0 - ax) / 3.0)
    return np.maximum(condyles, trochlea)


def femoral_cartilage_pattern(x, y, z) -> np.ndarray:
    """Template FC thickness (mm) before scaling, ~1.7-3.1 mm, smooth over the surface."""
    return 2.4 + 0.45 * np.sin(x / 8.0 + 0.3) * np.cos(y / 10.0) + 0.25 * np.cos(z / 9.0)


def tibial_cartilage_region(x, y, z, name: str) -> np.ndarray:
    """Articular region of TCM / TCL in [0, 1]: an ellipse on the plateau compartment, above ``h - 1``."""
    cx, cy = COMPARTMENTS[name]
    rho = np.sqrt(((x - cx) / COMPARTMENT_CARTILAGE_RADII[0]) ** 2 + ((y - cy) / COMPARTMENT_CARTILAGE_RADII[1]) ** 2)
    h = plateau_height(x, y)[0]
    return smoothstep((1.0 - rho) / 0.25) * smoothstep((z - h + 2.0) / 1.0)


def tibial_cartilage_pattern(x, y, name: str) -> np.ndarray:
    """Template TC thickness (mm): ~3.0 mm at the compartment centre, ~2.0 mm at its rim."""
    cx, cy = COMPARTMENTS[name]
    rho2 = ((x - cx) / COMPARTMENT_CARTILAGE_RADII[0]) ** 2 + ((y - cy) / COMPARTMENT_CARTILAGE_RADII[1]) ** 2
    return 1.9 + 1.1 * np.exp(-1.5 * rho2)


@dataclass
class KneeAnatomy:
    """One subject's anatomy in canonical coordinates: template + thickness scale + pathology.

    ``thickness_scale`` multiplies every cartilage thickness (a latent factor divided by the
    subject's size factor, so that world-space thickness follows the factor). Thickness is
    clipped to ``[1.5, 3.5]`` mm before lesions and tapering. ``plate_thickness`` (``None``, or
    factors (2,) for TCM, TCL: realistic plate variation) further multiplies the tibial plates'
    thickness, which is then clipped to ``PLATE_THICKNESS_BOUNDS_MM`` instead.
    """

    thickness_scale: float = 1.0
    osteophytes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    lesions: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    plate_thickness: np.ndarray | None = None

    @property
    def max_thickness_mm(self) -> float:
        """Largest cartilage thickness (mm) before the local stretch of the subject's map."""
        if self.plate_thickness is None:
            return MAX_THICKNESS_MM
        return max(MAX_THICKNESS_MM, PLATE_THICKNESS_BOUNDS_MM[1])

    # -- bones ---------------------------------------------------------------------------
    def bone_sdf(self, name: str, x, y, z) -> np.ndarray:
        """Signed distance (approx.) of bone ``name`` ('FB' or 'TB') with osteophytes."""
        if name == "FB":
            f = femur_template(x, y, z)
        elif name == "TB":
            f = tibia_template(x, y, z)
        else:
            raise KneeFMError(f"bone must be 'FB' or 'TB', got {name!r}")
        for row in self.osteophytes[self.osteophytes[:, 0] == BONE_CODES[name]]:
            f = smin(f, sphere(x, y, z, row[1:4], row[4]), 2.0)
        return f

    # -- cartilage -----------------------------------------------------------------------
    def cartilage_thickness(self, name: str, x, y, z) -> np.ndarray:
        """Local cartilage thickness (mm) of ``name`` after scaling, lesions and tapering."""
        if name == "FC":
            t = femoral_cartilage_pattern(x, y, z)
            region = femoral_cartilage_region(x, y, z)
        elif name in COMPARTMENTS:
            t = tibial_cartilage_pattern(x, y, name)
            region = tibial_cartilage_region(x, y, z, name)
        else:
            raise KneeFMError(f"cartilage must be one of {tuple(CARTILAGE_CODES)}, got {name!r}")
        if self.plate_thickness is not None and name in COMPARTMENTS:
            factor = self.thickness_scale * float(self.plate_thickness[tuple(COMPARTMENTS).index(name)])
            t = np.clip(t * factor, *PLATE_THICKNESS_BOUNDS_MM)
        else:
            t = np.clip(t * self.thickness_scale, MIN_THICKNESS_MM, MAX_THICKNESS_MM)
        for row in self.lesions[self.lesions[:, 0] == CARTILAGE_CODES[name]]:
            dist = np.sqrt((x - row[1]) ** 2 + (y - row[2]) ** 2 + (z - row[3]) ** 2)
            bump = smoothstep((row[4] - dist) / (0.35 * row[4]))
            t = t * (1.0 - row[5] * bump)
        return t * region

    def cartilage_field(self, name: str, x, y, z, bone_sdf: np.ndarray | None = None) -> np.ndarray:
        """Implicit function of cartilage ``name``: ``max(-f_B, f_B - t)``, negative inside.

        The shell where it is negative is ``0 < f_B <= t``; where ``t < 0.3`` mm there is no
        cartilage (the field is then ``>= 0``). ``bone_sdf`` may pass a precomputed ``f_B``.
        """
        fb = self.bone_sdf(CARTILAGE_BONE[name], x, y, z) if bone_sdf is None else bone_sdf
        t = self.cartilage_thickness(name, x, y, z)
        g = np.maximum(-fb, fb - t)
        return np.where(t < 0.3, np.maximum(g, 0.3 - t), g)

    def field(self, name: str, x, y, z) -> np.ndarray:
        """Implicit function (negative inside) of any of the five structures."""
        if name in BONE_CODES:
            return self.bone_sdf(name, x, y, z)
        return self.cartilage_field(name, x, y, z)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Parameters as arrays (for the ground-truth ``.npz``; ``plate_thickness`` only when set)."""
        out = {"thickness_scale": np.float64(self.thickness_scale),
               "osteophytes": np.asarray(self.osteophytes, float).reshape(-1, 5),
               "lesions": np.asarray(self.lesions, float).reshape(-1, 6)}
        if self.plate_thickness is not None:
            out["plate_thickness"] = np.asarray(self.plate_thickness, float).reshape(len(COMPARTMENTS))
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "KneeAnatomy":
        plate = arrays.get("plate_thickness")
        return cls(float(arrays["thickness_scale"]), np.asarray(arrays["osteophytes"], float).reshape(-1, 5),
                   np.asarray(arrays["lesions"], float).reshape(-1, 6),
                   None if plate is None else np.asarray(plate, float).reshape(len(COMPARTMENTS)))


def project_to_surface(fun, points: np.ndarray, iterations: int = 20, h: float = 1e-3) -> np.ndarray:
    """Project ``points (m, 3)`` onto the zero set of ``fun(x, y, z)`` by Newton steps.

    ``p <- p - f(p) grad f / |grad f|^2`` with a central-difference gradient (step ``h`` mm).
    Returns ``(m, 3)`` projected points (float64).
    """
    p = np.array(points, dtype=np.float64)
    for _ in range(iterations):
        f = fun(p[:, 0], p[:, 1], p[:, 2])
        g = np.stack([(fun(*(p + h * e).T) - fun(*(p - h * e).T)) / (2 * h) for e in np.eye(3)], axis=1)
        p = p - (f / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
    return p


def sample_canonical_surface(name: str, n: int, seed: int = 0, anatomy: KneeAnatomy | None = None,
                             z_range: tuple[float, float] = (-45.0, 45.0)) -> np.ndarray:
    """About ``n`` points (m <= n, 3) on the canonical surface of ``name`` within ``z_range``.

    Random points near the structure are Newton-projected onto its zero set; points that do
    not converge (``|f| > 1e-3`` mm) are dropped.
    """
    anatomy = anatomy or KneeAnatomy()
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-45.0, -45.0, z_range[0]]), np.array([45.0, 40.0, z_range[1]])
    cand = rng.uniform(lo, hi, size=(40 * n, 3))
    fun = lambda x, y, z: anatomy.field(name, x, y, z)  # noqa: E731
    f0 = fun(*cand.T)
    cand = cand[np.abs(f0) < 3.0][:n]
    p = project_to_surface(fun, cand)
    ok = (np.abs(fun(*p.T)) < 1e-3) & (p[:, 2] >= z_range[0]) & (p[:, 2] <= z_range[1])
    return p[ok]
