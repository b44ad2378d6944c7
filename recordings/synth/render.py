"""Per-frame rendering of one scene: objects by rasterisation, table and room by ray casting,
Lambert + ambient + camera fill + weak specular shading, object shadows from a shadow map,
a slight optical blur and sensor noise.

Outputs: colour (H, W, 3) uint8 RGB, exact depth (H, W) float64 metres (camera z) and the
label image (H, W) uint8 (catalogue index, 0 = table and room).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from geometry.transforms import invert_T
from .objects import ObjectModel
from .meshes import texture_lookup
from .raster import rasterize
from .room import SURFACE_NORMALS, Room, table_luminance

__all__ = ["Light", "random_light", "Renderer", "intrinsics"]


def intrinsics(width: int, height: int) -> np.ndarray:
    """YCB-Video camera 1 intrinsics (640 x 480) scaled to ``width`` x ``height`` pixels."""
    sx, sy = width / 640.0, height / 480.0
    return np.array([[1066.778 * sx, 0.0, 312.9869 * sx], [0.0, 1067.487 * sy, 241.3109 * sy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Light:
    """A directional light ``direction_world`` (unit, pointing towards the light) of strength
    ``diffuse``, uniform ``ambient``, a fill light from the camera and a specular term."""
    direction_world: np.ndarray
    diffuse: float
    ambient: float
    fill: float
    specular: float
    shininess: float


def random_light(rng: np.random.Generator) -> Light:
    el, az = np.radians(rng.uniform(45, 80)), rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return Light(d, float(rng.uniform(0.55, 0.75)), float(rng.uniform(0.25, 0.4)), float(rng.uniform(0.08, 0.18)),
                 float(rng.uniform(0.08, 0.2)), float(rng.uniform(15, 40)))


_SHADOW_RES = 256            # shadow-map pixels per side
_SHADOW_BIAS = 0.004         # metres
_RGB_NOISE = 2.0             # sensor noise standard deviation, 8-bit levels


def _uniform_noise(rng: np.random.Generator, shape, std: float) -> np.ndarray:
    """Zero-mean uniform noise of standard deviation ``std`` (much cheaper than Gaussian)."""
    return (rng.random(shape, dtype=np.float32) - np.float32(0.5)) * np.float32(std * np.sqrt(12.0))


class Renderer:
    """Renders ``models`` (in that order) standing in ``room`` under ``light`` with
    intrinsics ``K`` (3x3) at ``width`` x ``height``; the shadow map covers the disc of
    ``scene_radius`` metres about ``scene_centre`` (world, metres)."""

    def __init__(self, models: Sequence[ObjectModel], room: Room, light: Light, K: np.ndarray, width: int,
                 height: int, scene_centre: np.ndarray, scene_radius: float):
        self.models, self.room, self.light = list(models), room, light
        self.K, self.width, self.height = np.asarray(K, float), int(width), int(height)
        offs = np.cumsum([0] + [len(m.vertices) for m in self.models])
        self.vertex_offsets = offs
        self.vertices = np.concatenate([m.vertices for m in self.models])
        self.normals_xyz = [np.ascontiguousarray(c) for c in np.concatenate([m.normals for m in self.models]).T]
        self.faces = np.concatenate([m.faces + o for m, o in zip(self.models, offs)])
        self.face_object = np.concatenate([np.full(len(m.faces), k) for k, m in enumerate(self.models)])
        self.face_material = np.concatenate([m.face_material for m in self.models])
        self.labels = np.array([m.index for m in self.models], np.uint8)
        self.uv = np.concatenate([m.uv if m.uv is not None and m.texture is not None else np.zeros((len(m.vertices), 2))
                                  for m in self.models])
        jj, ii = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        self.ray_x = ((jj - K[0, 2]) / K[0, 0]).ravel()        # camera ray (x, y, 1) per pixel
        self.ray_y = ((ii - K[1, 2]) / K[1, 1]).ravel()
        self.ray_norm = np.sqrt(self.ray_x ** 2 + self.ray_y ** 2 + 1.0)
        self.texel = float(np.clip(round(0.0015 * 640 / max(width, 1), 5), 0.0015, 0.01))   # table texture, metres
        table_luminance(self.texel)                                # bake (cached) before the first frame
        # shadow camera: far along the light, looking at the scene centre
        d = 4.0
        self.T_world_light = _look_at_one(scene_centre + d * light.direction_world, scene_centre)
        self.T_light_world = invert_T(self.T_world_light)
        f = _SHADOW_RES / 2 / ((scene_radius + 0.05) / d)
        self.K_light = np.array([[f, 0, _SHADOW_RES / 2 - 0.5], [0, f, _SHADOW_RES / 2 - 0.5], [0, 0, 1.0]])

    def _posed_vertices(self, T_a_objs: Sequence[np.ndarray]) -> np.ndarray:
        out = np.empty_like(self.vertices)
        for k, T in enumerate(T_a_objs):
            a, b = self.vertex_offsets[k], self.vertex_offsets[k + 1]
            out[a:b] = self.vertices[a:b] @ T[:3, :3].T + T[:3, 3]
        return out

    def _shadow_map(self, T_world_objs: Sequence[np.ndarray]) -> np.ndarray:
        """Depth (flat, light-camera z in metres, inf = empty) of the objects seen from the light."""
        V = self._posed_vertices([self.T_light_world @ T for T in T_world_objs])
        r = rasterize(V, self.faces, self.K_light, _SHADOW_RES, _SHADOW_RES)
        zmap = np.full(_SHADOW_RES * _SHADOW_RES, np.inf)
        zmap[r.pixels] = r.depth
        return zmap

    def _lit(self, px, py, pz, ndl, smap) -> np.ndarray:
        """1 where world points (px, py, pz) (M,) see the light, 0 in the objects' shadows
        (and where they face away from it); ``ndl`` (M,) is the cosine of the light
        incidence (it also sets a slope-scaled depth bias)."""
        lit = np.zeros(len(px), np.float32)
        front = np.nonzero(ndl > 0)[0]
        px, py, pz, ndl = px[front], py[front], pz[front], ndl[front]
        R, t = self.T_light_world[:3, :3], self.T_light_world[:3, 3]
        qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        f, c = self.K_light[0, 0], self.K_light[0, 2]
        s = f / qz
        u = ((R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]) * s + (c + 0.5)).astype(np.int64)
        v = ((R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]) * s + (c + 0.5)).astype(np.int64)
        inside = (u >= 0) & (u < _SHADOW_RES) & (v >= 0) & (v < _SHADOW_RES)
        idx = np.where(inside, v * _SHADOW_RES + u, 0)
        cosl = np.clip(ndl, 0.1, 1.0)
        bias = _SHADOW_BIAS + 1.5 * (qz / f) * np.sqrt(1 - cosl * cosl) / cosl
        lit[front] = ~(inside & (np.take(smap, idx) < qz - bias))
        return lit

    def render(self, T_world_cam: np.ndarray, T_world_objs: Sequence[np.ndarray], rng: np.random.Generator):
        """Render one frame; returns (rgb uint8 (H, W, 3), depth float64 (H, W), label uint8 (H, W))."""
        H, W, L = self.height, self.width, self.light
        T_cam_world = invert_T(T_world_cam)
        R_wc, t_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
        smap = self._shadow_map(T_world_objs)
        rgb = np.empty((3, H * W), np.float32)                     # channel planes
        depth = np.empty(H * W)
        label = np.zeros(H * W, np.uint8)

        # objects; fragments sorted by object so that each object's pixels form one slice
        V_cam = self._posed_vertices([T_cam_world @ T for T in T_world_objs])
        r = rasterize(V_cam, self.faces, self.K, W, H)
        obj = self.face_object[r.faces]
        order = np.argsort(obj, kind="stable")
        pix, faces, z, obj = r.pixels[order], r.faces[order], r.depth[order], obj[order]
        bary = np.take(r.bary, order, axis=0)
        bounds = np.searchsorted(obj, np.arange(len(self.models) + 1))
        label[pix] = self.labels[obj]
        depth[pix] = z
        rx, ry = self.ray_x[pix], self.ray_y[pix]
        c_w = np.stack([rx * z, ry * z, z], 1) @ R_wc.T + t_wc     # world-frame points
        fv = np.take(self.faces, faces, axis=0).T                  # (3, M) vertex ids
        n_model = np.empty((len(pix), 3))
        for a in range(3):
            na = self.normals_xyz[a]
            n_model[:, a] = (bary[:, 0] * np.take(na, fv[0]) + bary[:, 1] * np.take(na, fv[1])
                             + bary[:, 2] * np.take(na, fv[2]))
        n_model /= np.sqrt(np.einsum("ij,ij->i", n_model, n_model))[:, None]
        n_world = np.empty_like(n_model)
        albedo = np.empty((len(pix), 3), np.float32)
        for k, m in enumerate(self.models):
            a, b = bounds[k], bounds[k + 1]
            if b > a:
                T = T_world_objs[k]
                p_model = (c_w[a:b] - T[:3, 3]) @ T[:3, :3]
                if m.texture is not None:
                    w, f = bary[a:b], fv[:, a:b]
                    uv = (w[:, 0:1] * self.uv[f[0]] + w[:, 1:2] * self.uv[f[1]] + w[:, 2:3] * self.uv[f[2]])
                    albedo[a:b] = texture_lookup(m.texture, uv)
                else:
                    albedo[a:b] = m.albedo(p_model, n_model[a:b], self.face_material[faces[a:b]])
                n_world[a:b] = n_model[a:b] @ T[:3, :3].T
        view_w = -(np.stack([rx, ry, np.ones_like(rx)], 1) @ R_wc.T) / self.ray_norm[pix][:, None]
        ndl = n_world @ L.direction_world
        lit = self._lit(*c_w.T, ndl, smap)
        ndv = np.abs(np.einsum("ij,ij->i", n_world, view_w))
        h = view_w + L.direction_world
        h /= np.sqrt(np.einsum("ij,ij->i", h, h))[:, None]
        spec = (L.specular * np.maximum(np.einsum("ij,ij->i", n_world, h), 0.0) ** L.shininess * lit)
        shade = (L.ambient + L.diffuse * ndl * lit + L.fill * ndv).astype(np.float32)   # lit = 0 where ndl <= 0
        spec = spec.astype(np.float32)
        for c in range(3):
            rgb[c, pix] = albedo[:, c] * shade + spec

        # table and room behind them
        bg = np.ones(H * W, bool)
        bg[pix] = False
        bg = np.nonzero(bg)[0]
        rx, ry = self.ray_x[bg], self.ray_y[bg]
        dx = R_wc[0, 0] * rx + R_wc[0, 1] * ry + R_wc[0, 2]
        dy = R_wc[1, 0] * rx + R_wc[1, 1] * ry + R_wc[1, 2]
        dz = R_wc[2, 0] * rx + R_wc[2, 1] * ry + R_wc[2, 2]
        t, sid, alb = self.room.cast(t_wc, dx, dy, dz, self.texel)
        depth[bg] = t
        ndl_bg = (SURFACE_NORMALS @ L.direction_world)[sid]
        axis = np.minimum(sid // 2, 2)                             # every surface is axis-aligned
        ndv = np.abs(np.where(axis == 0, dx, np.where(axis == 1, dy, dz))) / self.ray_norm[bg]
        lit = (ndl_bg > 0).astype(np.float32)
        low = np.nonzero((sid == 6) | (sid == 4))[0]               # only table and floor catch shadows
        lit[low] = self._lit(t_wc[0] + t[low] * dx[low], t_wc[1] + t[low] * dy[low], t_wc[2] + t[low] * dz[low],
                             ndl_bg[low], smap)
        shade = L.ambient + L.diffuse * ndl_bg * lit + L.fill * ndv
        shade = shade.astype(np.float32)
        for c in range(3):
            rgb[c, bg] = alb[:, c] * shade

        img = cv2.merge([p.reshape(H, W) for p in rgb]) * np.float32(255.0)
        img = cv2.GaussianBlur(img, (3, 3), 0.6)
        img += _uniform_noise(rng, (H, W, 3), _RGB_NOISE)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8), depth.reshape(H, W), label.reshape(H, W)


def _look_at_one(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - position
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, position
    return T
