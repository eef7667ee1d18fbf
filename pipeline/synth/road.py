"""A road surface that is not one plane: parabolic camber, a vertical curve, kerbs up to sidewalks.

World frame as in `scene`: X right, Y up, Z forward (m); the left camera stands camera_height above
the road point (0, 0, 0) beneath it.  The surface is a height field Y = height(X, Z):

    profile(Z)   0 before grade_start; a vertical curve whose grade grows linearly from 0 to `grade`
                 over grade_length (Y = grade (Z - z0)^2 / (2 L)); then the constant grade.
    camber(X)    a parabolic crown at crown_x falling off to both sides, slope `cross_slope` at a
                 distance (edge_left + edge_right) / 2 from the crown; 0 under the camera.
    sides        the road ends at X = -edge_left and X = +edge_right.  Beyond an edge the surface is
                 flat across, kerb_left / kerb_right above the road's edge (a sidewalk behind a kerb
                 face); a side whose kerb is 0 is a flush apron that is still road.  strip_left /
                 strip_right: a flush parking strip or bike lane inside the edge (road as well).

So height = profile(Z) + camber(clip(X, -edge_left, edge_right)) + the kerb of the side X is beyond.
Along a ray every piece is a quadratic in the ray parameter, which `intersect` solves in closed
form (exact truth, no marching).  The ground class is the road (lanes, strips, flush aprons); the
sidewalk top and the kerb face are obstacles.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["Road", "sample_road", "ROAD_MODELS", "KERB_RANGE_M", "EDGE_RANGE_M"]

ROAD_MODELS = ("flat", "curved")
EDGE_RANGE_M = (3.0, 6.0)  # lateral offset of a road edge (kerb line) from the camera
KERB_RANGE_M = (0.08, 0.16)  # kerb step height
CROSS_SLOPE_RANGE = (0.02, 0.03)
GRADE_RANGE = (0.02, 0.05)  # |final grade|; the sign is drawn (sag or crest)


@dataclass(frozen=True)
class Road:
    """One scene's road surface (see the module docstring); lengths in metres, slopes as fractions."""

    cross_slope: float
    crown_x: float
    grade: float
    grade_start: float
    grade_length: float
    edge_left: float
    edge_right: float
    kerb_left: float
    kerb_right: float
    strip_left: float
    strip_right: float

    def __post_init__(self) -> None:
        if not (self.edge_left > 0 and self.edge_right > 0):
            raise ValueError(f"road edges must lie beside the camera, got {self.edge_left}, {self.edge_right}")
        if not (self.grade_start > 0 and self.grade_length > 0):
            raise ValueError(f"vertical curve must start ahead and have a length, got "
                             f"{self.grade_start}, {self.grade_length}")
        if min(self.kerb_left, self.kerb_right, self.strip_left, self.strip_right) < 0:
            raise ValueError("kerb heights and strip widths must be >= 0")

    # -- the height field ----------------------------------------------------------------------
    @property
    def camber_k(self) -> float:
        """Curvature of the crown: camber(X) = -k (X - crown_x)^2 + k crown_x^2."""
        return self.cross_slope / (self.edge_left + self.edge_right)

    def profile_pieces(self) -> tuple[tuple[float, float, float, float, float], ...]:
        """The longitudinal profile as (z_lo, z_hi, a, b, e): Y = a Z^2 + b Z + e on z_lo <= Z < z_hi."""
        z0, length, g = self.grade_start, self.grade_length, self.grade
        z1 = z0 + length
        return ((-np.inf, z0, 0.0, 0.0, 0.0),
                (z0, z1, g / (2 * length), -g * z0 / length, g * z0 * z0 / (2 * length)),
                (z1, np.inf, 0.0, g, -g * (z0 + length / 2)))

    def profile(self, z: np.ndarray) -> np.ndarray:
        """Road height (m) along the centre line at forward distance z, float64."""
        z = np.asarray(z, np.float64)
        z0, length, g = self.grade_start, self.grade_length, self.grade
        s = np.clip(z - z0, 0, None)
        return np.where(s < length, g * s * s / (2 * length), g * (s - length / 2))

    def profile_slope(self, z: np.ndarray) -> np.ndarray:
        """dY/dZ of the profile, float64."""
        return self.grade * np.clip((np.asarray(z, np.float64) - self.grade_start) / self.grade_length, 0, 1)

    def camber(self, x: np.ndarray) -> np.ndarray:
        """Cross-section height (m) at lateral position x (0 under the camera), float64."""
        x = np.asarray(x, np.float64)
        k = self.camber_k
        return -k * (x - self.crown_x) ** 2 + k * self.crown_x ** 2

    def height(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Surface height Y (m) at world (x, z): road, kerb steps and the sidewalks beyond, float64."""
        x = np.asarray(x, np.float64)
        y = self.profile(z) + self.camber(np.clip(x, -self.edge_left, self.edge_right))
        y = y + np.where(x < -self.edge_left, self.kerb_left, 0.0)
        return y + np.where(x > self.edge_right, self.kerb_right, 0.0)

    def is_road(self, x: np.ndarray) -> np.ndarray:
        """Whether the surface at lateral position x is road (ground class): inside the edges, or
        beyond an edge without a kerb."""
        x = np.asarray(x)
        return ((x >= -self.edge_left) | (self.kerb_left == 0)) & ((x <= self.edge_right) | (self.kerb_right == 0))

    def lane_limits(self) -> tuple[float, float]:
        """Where the lanes end on the left and right (distances from the camera): at a strip's
        inner side, or 0.35 m inside an edge without a strip (edge lines are painted there)."""
        return (self.edge_left - (self.strip_left if self.strip_left > 0 else 0.35),
                self.edge_right - (self.strip_right if self.strip_right > 0 else 0.35))

    def edge(self, side: int) -> float:
        """Lateral distance of the road edge on side -1 (left) or +1 (right)."""
        return self.edge_left if side < 0 else self.edge_right

    def min_height(self, xs: np.ndarray, zs: np.ndarray) -> float:
        """Lowest surface point under the footprint points (xs, zs): where an object's base goes."""
        return float(np.min(self.height(xs, zs)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    # -- ray casting ---------------------------------------------------------------------------
    def intersect(self, origin: np.ndarray, dirs: tuple[np.ndarray, np.ndarray, np.ndarray]):
        """Nearest hit of the rays origin + t * dirs with the surface: (t, part), t float64 (inf =
        none), part int8: 0 road, 1 beyond the left edge, 2 beyond the right edge, 3 left kerb face,
        4 right kerb face.  dirs: three (H, W) arrays (world x, y, z)."""
        ox, oy, oz = (float(v) for v in origin)
        shape = np.shape(dirs[0])
        best = np.full(shape, np.inf)
        part = np.zeros(shape, np.int8)
        k, xl, xr = self.camber_k, -self.edge_left, self.edge_right
        top = k * self.crown_x ** 2 + max(self.kerb_left, self.kerb_right)  # no surface point is higher
        rise = max(self.grade, 0.0)  # ... than top + rise * Z ahead (Z >= 0)
        dx, dy, dz = (np.asarray(d, np.float64).ravel() for d in dirs)
        if oy - rise * max(oz, 0.0) > top:  # a ray climbing at least as steeply as the road never meets it
            rays = np.flatnonzero((dy < rise * dz) | (dz <= 0))
            dx, dy, dz = dx[rays], dy[rays], dz[rays]
        else:
            rays = np.arange(dx.size)
        ray = (ox, oy, oz, dx, dy, dz)
        # camber(X) = k2 X^2 + k1 X (+ 0) on the road; flat across beyond each edge, at the edge's
        # height plus its kerb
        parts = [
            (-k, 2 * k * self.crown_x, 0.0, lambda x: (x >= xl) & (x <= xr)),
            (0.0, 0.0, float(self.camber(xl)) + self.kerb_left, lambda x: x < xl),
            (0.0, 0.0, float(self.camber(xr)) + self.kerb_right, lambda x: x > xr),
        ]
        t_best = np.full(dx.shape, np.inf)
        p_best = np.zeros(dx.shape, np.int8)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for p, (c2, c1, c0, inside) in enumerate(parts):
                t = self._first_hit(ray, c2, c1, c0, inside)
                nearer = t < t_best
                t_best[nearer], p_best[nearer] = t[nearer], p
            for p, (x_face, kerb) in ((3, (xl, self.kerb_left)), (4, (xr, self.kerb_right))):
                if kerb <= 0:
                    continue
                t = (x_face - ox) / dx
                base = self.profile(oz + t * dz) + float(self.camber(x_face))
                y = oy + t * dy
                ok = (t > 1e-3) & np.isfinite(t) & (y >= base) & (y <= base + kerb) & (t < t_best)
                t_best[ok], p_best[ok] = t[ok], p
        best.ravel()[rays], part.ravel()[rays] = t_best, p_best
        return best, part

    def _first_hit(self, ray, c2: float, c1: float, c0: float, inside) -> np.ndarray:
        """Smallest t > 0 where the rays (ox, oy, oz, dx, dy, dz) meet Y = profile(Z) + c2 X^2 +
        c1 X + c0 at an X where inside(X) holds; inf where they do not."""
        ox, oy, oz, dx, dy, dz = ray
        best = np.full(dx.shape, np.inf)
        for z_lo, z_hi, a, b, e in self.profile_pieces():
            # f(t) = Y(t) - surface(t) = A t^2 + B t + C along the ray, on this profile piece
            qa = -a * dz * dz - c2 * dx * dx
            qb = dy - (2 * a * oz + b) * dz - (2 * c2 * ox + c1) * dx
            qc = oy - (a * oz * oz + b * oz + e) - (c2 * ox * ox + c1 * ox + c0)
            disc = qb * qb - 4 * qa * qc
            # numerically stable roots: q / A and C / q (the second is the linear root when A -> 0)
            q = -0.5 * (qb + np.copysign(np.sqrt(np.maximum(disc, 0)), qb))
            for t in (q / qa, qc / q):
                z, x = oz + t * dz, ox + t * dx
                ok = (disc >= 0) & np.isfinite(t) & (t > 1e-3) & (z >= z_lo) & (z < z_hi) & inside(x) & (t < best)
                best[ok] = t[ok]
        return best


def sample_road(rng: np.random.Generator, lane_width: float) -> Road:
    """A random curved road: camber 2-3 %, a grade change of 2-5 % (up or down) starting 5-30 m ahead
    over 20-60 m, road edges 3-6 m from the camera, a kerb of 8-16 cm on both sides or on one
    (the other a flush apron), sometimes a flush parking strip / bike lane inside an edge."""
    edges = rng.uniform(*EDGE_RANGE_M, size=2)
    kerb_sides = [(True, True), (True, False), (False, True)][int(rng.choice(3, p=[0.6, 0.2, 0.2]))]
    kerbs = [float(rng.uniform(*KERB_RANGE_M)) if has else 0.0 for has in kerb_sides]
    strips = []
    for edge in edges:
        width = float(rng.uniform(1.5, 2.5))
        strips.append(width if rng.uniform() < 0.4 and edge - width >= lane_width / 2 + 0.7 else 0.0)
    grade = float(rng.uniform(*GRADE_RANGE)) * float(rng.choice([-1.0, 1.0]))
    return Road(cross_slope=float(rng.uniform(*CROSS_SLOPE_RANGE)), crown_x=float(edges[1] - edges[0]) / 2,
                grade=grade, grade_start=float(rng.uniform(5, 30)), grade_length=float(rng.uniform(20, 60)),
                edge_left=float(edges[0]), edge_right=float(edges[1]), kerb_left=kerbs[0], kerb_right=kerbs[1],
                strip_left=strips[0], strip_right=strips[1])
