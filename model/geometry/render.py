"""Headless rendering of coloured triangle meshes with pybullet's TinyRenderer.

Cameras use the OpenCV pinhole convention (x right, y down, z forward; pixel
``(u, v)`` is column ``u``, row ``v``, integer coordinates at pixel centres);
:func:`opengl_matrices` converts them to the OpenGL view/projection matrices
pybullet takes.  Everything is in metres and the caller's world frame.

pybullet is imported only here (an optional dependency, like the simulation
metrics).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Camera",
    "RenderMesh",
    "RenderResult",
    "Renderer",
    "image_grid",
    "opengl_matrices",
    "render_meshes",
    "save_png",
]

# OpenCV camera (y down, z forward) -> OpenGL camera (y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class RenderMesh:
    """A triangle mesh with one colour.

    Attributes
    ----------
    vertices : (V, 3) float
        Positions in metres, world frame.
    faces : (F, 3) int
        Triangles indexing ``vertices``.
    rgba : (4,) float
        Colour and opacity in [0, 1].
    """

    vertices: NDArray[np.floating[Any]]
    faces: NDArray[np.integer[Any]]
    rgba: ArrayLike = (0.8, 0.8, 0.8, 1.0)


@dataclass
class Camera:
    """A pinhole camera, OpenCV convention.

    Attributes
    ----------
    K : (3, 3) float
        Intrinsics in pixels: ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
    T_world_to_cam : (4, 4) float
        Extrinsics: ``x_cam = T[:3, :3] @ x_world + T[:3, 3]`` (metres).
    width, height : int
        Image size in pixels.
    near, far : float
        Clipping distances along the camera z axis, metres.
    """

    K: NDArray[np.float64]
    T_world_to_cam: NDArray[np.float64]
    width: int
    height: int
    near: float = 0.01
    far: float = 2.0

    @classmethod
    def look_at(
        cls,
        eye: ArrayLike,
        target: ArrayLike,
        up: ArrayLike = (0.0, 0.0, 1.0),
        fov_deg: float = 40.0,
        width: int = 256,
        height: int = 256,
        near: float = 0.01,
        far: float = 2.0,
    ) -> Camera:
        """A camera at ``eye`` (metres, world) looking at ``target``.

        ``fov_deg`` is the vertical field of view; pixels are square and the
        principal point is the image centre.
        """
        fy = 0.5 * height / np.tan(np.radians(fov_deg) / 2.0)
        K = np.array(
            [[fy, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )
        from model.geometry.transforms import look_at

        T = look_at(np.asarray(eye, float), np.asarray(target, float), np.asarray(up, float))
        return cls(K=K, T_world_to_cam=T, width=width, height=height, near=near, far=far)

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Pixel coordinates (n, 2) ``(u, v)`` of world points (n, 3), metres."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cam = points @ self.T_world_to_cam[:3, :3].T + self.T_world_to_cam[:3, 3]
        uvw = cam @ np.asarray(self.K, dtype=np.float64).T
        return uvw[:, :2] / uvw[:, 2:3]


def opengl_matrices(camera: Camera) -> tuple[list[float], list[float]]:
    """pybullet view and projection matrices (column-major, 16 floats each).

    The view matrix is ``diag(1, -1, -1, 1) @ T_world_to_cam``.  The
    projection is OpenCV's ``K`` in OpenGL form, shifted for TinyRenderer,
    which samples pixel ``(u, v)`` of its y-up window at integer window
    coordinates ``(u, height - 1 - v)``: so a point projected by ``K, T`` at
    integer ``(u, v)`` is drawn on column ``u``, row ``v`` (measured within
    0.1 px in the tests).
    """
    K = np.asarray(camera.K, dtype=np.float64)
    w, h, n, f = camera.width, camera.height, camera.near, camera.far
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    view = _CV_TO_GL @ np.asarray(camera.T_world_to_cam, dtype=np.float64)
    projection = np.array(
        [
            [2.0 * fx / w, -2.0 * skew / w, 1.0 - 2.0 * cx / w, 0.0],
            [0.0, 2.0 * fy / h, 2.0 * (cy + 1.0) / h - 1.0, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return view.T.reshape(-1).tolist(), projection.T.reshape(-1).tolist()


@dataclass
class RenderResult:
    """A rendered image.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
        Colour image, background composited where ``seg == -1``.
    depth : (H, W) float32
        Metres along the camera z axis; 0 on background.
    seg : (H, W) int16
        Index into the rendered mesh list; -1 on background.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    seg: NDArray[np.int16]


class Renderer:
    """A pybullet DIRECT connection reused across renders.

    Parameters
    ----------
    shadow : bool
        Let TinyRenderer cast shadows (slower).

    Examples
    --------
    >>> with Renderer() as renderer:                           # doctest: +SKIP
    ...     image = renderer.render(meshes, camera).rgb
    """

    def __init__(self, shadow: bool = False) -> None:
        import pybullet

        self._p = pybullet
        self.shadow = shadow
        self._client = pybullet.connect(pybullet.DIRECT)

    def close(self) -> None:
        """Disconnect from pybullet; the renderer is unusable afterwards."""
        if self._client >= 0:
            self._p.disconnect(physicsClientId=self._client)
            self._client = -1

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    def render(
        self,
        meshes: Sequence[RenderMesh],
        camera: Camera,
        light_direction: ArrayLike | None = None,
        ambient: float = 0.6,
        diffuse: float = 0.35,
        specular: float = 0.05,
        background: NDArray[np.uint8] | Sequence[int] = (255, 255, 255),
    ) -> RenderResult:
        """Render ``meshes`` seen by ``camera``.

        Parameters
        ----------
        meshes : sequence of RenderMesh
            Meshes in metres, world frame; ``seg`` indexes this sequence.
        camera : Camera
            Pinhole camera (OpenCV convention).
        light_direction : (3,) float, optional
            World direction pointing towards the light; default: from the
            scene towards the camera (a head light).
        ambient, diffuse, specular : float
            TinyRenderer lighting coefficients.
        background : (3,) int or (H, W, 3) uint8
            Colour or image shown where no mesh is.

        Returns
        -------
        RenderResult
            Colour, metric depth and mesh-index segmentation.
        """
        return self.render_views(
            meshes, [camera], light_direction, ambient, diffuse, specular, background
        )[0]

    def render_views(
        self,
        meshes: Sequence[RenderMesh],
        cameras: Sequence[Camera],
        light_direction: ArrayLike | None = None,
        ambient: float = 0.6,
        diffuse: float = 0.35,
        specular: float = 0.05,
        background: NDArray[np.uint8] | Sequence[int] = (255, 255, 255),
    ) -> list[RenderResult]:
        """Render the same meshes from several cameras, uploading them once.

        Parameters are those of :meth:`render`; a default head light follows
        each camera.
        """
        p, client = self._p, self._client
        if client < 0:
            raise RuntimeError("renderer is closed")
        bodies: list[int] = []
        results = []
        try:
            for mesh in meshes:
                vertices = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
                faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
                if len(faces) == 0:
                    bodies.append(-2)  # never matches a pybullet id
                    continue
                # Explicit vertex normals: without them pybullet derives normals
                # from vertex positions (as if every mesh were centred at the origin).
                normals = _vertex_normals(vertices, faces)
                shape = p.createVisualShape(
                    p.GEOM_MESH,
                    vertices=vertices.tolist(),
                    indices=faces.reshape(-1).tolist(),
                    normals=normals.tolist(),
                    rgbaColor=[float(c) for c in np.asarray(mesh.rgba, dtype=float)],
                    physicsClientId=client,
                )
                bodies.append(
                    p.createMultiBody(
                        baseMass=0.0, baseVisualShapeIndex=shape, physicsClientId=client
                    )
                )
            for camera in cameras:
                light = light_direction
                if light is None:
                    # Camera -z axis in world = direction from the scene to the camera.
                    light = -np.asarray(camera.T_world_to_cam, dtype=np.float64)[2, :3]
                view, projection = opengl_matrices(camera)
                image = p.getCameraImage(
                    camera.width,
                    camera.height,
                    viewMatrix=view,
                    projectionMatrix=projection,
                    renderer=p.ER_TINY_RENDERER,
                    lightDirection=[float(c) for c in np.asarray(light).reshape(3)],
                    lightAmbientCoeff=ambient,
                    lightDiffuseCoeff=diffuse,
                    lightSpecularCoeff=specular,
                    shadow=int(self.shadow),
                    physicsClientId=client,
                )
                results.append(_decode(image, camera, bodies, background))
        finally:
            # Visual shapes outlive removeBody; a reset frees them all.
            p.resetSimulation(physicsClientId=client)
        return results


def _decode(
    image: tuple[Any, ...],
    camera: Camera,
    bodies: list[int],
    background: NDArray[np.uint8] | Sequence[int],
) -> RenderResult:
    """pybullet's (w, h, rgba, depth buffer, body ids) -> RenderResult."""
    _, _, rgba, depth_buffer, seg_buffer = image
    shape_hw = (camera.height, camera.width)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape_hw, 4)[..., :3].copy()
    body_ids = np.asarray(seg_buffer, dtype=np.int64).reshape(shape_hw)
    lookup = np.full(max(bodies, default=0) + 2, -1, dtype=np.int16)
    for index, body in enumerate(bodies):
        if body >= 0:
            lookup[body] = index
    seg = np.where(
        (body_ids >= 0) & (body_ids < len(lookup) - 1), lookup[np.clip(body_ids, 0, None)], -1
    ).astype(np.int16)
    # OpenGL depth buffer in [0, 1] -> metric z: z = f n / (f - (f - n) d).
    z_buffer = np.asarray(depth_buffer, dtype=np.float64).reshape(shape_hw)
    n, f = camera.near, camera.far
    depth = (f * n / (f - (f - n) * z_buffer)).astype(np.float32)
    background_mask = seg < 0
    depth[background_mask] = 0.0
    rgb[background_mask] = _background_pixels(background, shape_hw)[background_mask]
    return RenderResult(rgb=rgb, depth=depth, seg=seg)


def _background_pixels(
    background: NDArray[np.uint8] | Sequence[int], shape_hw: tuple[int, int]
) -> NDArray[np.uint8]:
    array = np.asarray(background)
    if array.shape == (3,):
        return np.broadcast_to(array.astype(np.uint8), (*shape_hw, 3))
    if array.shape != (*shape_hw, 3):
        raise ValueError(
            f"background must be an RGB colour or a {shape_hw + (3,)} image, got {array.shape}"
        )
    return array.astype(np.uint8)


def render_meshes(
    meshes: Sequence[RenderMesh],
    camera: Camera,
    light_direction: ArrayLike | None = None,
    ambient: float = 0.6,
    background: NDArray[np.uint8] | Sequence[int] = (255, 255, 255),
) -> RenderResult:
    """Render once with a throw-away :class:`Renderer` (see :meth:`Renderer.render`)."""
    with Renderer() as renderer:
        return renderer.render(
            meshes, camera, light_direction=light_direction, ambient=ambient,
            background=background,
        )


def save_png(path: str | Path, rgb: NDArray[np.uint8]) -> None:
    """Write an (H, W, 3) uint8 image as PNG."""
    from PIL import Image

    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(Path(path), format="PNG")


def image_grid(
    images: Sequence[NDArray[np.uint8]], cols: int, fill: int = 255
) -> NDArray[np.uint8]:
    """Tile equally sized (H, W, 3) uint8 images row-major into a grid.

    Missing cells of the last row are filled with ``fill``.
    """
    if not images:
        raise ValueError("image_grid needs at least one image")
    if cols < 1:
        raise ValueError(f"cols must be positive, got {cols}")
    h, w = images[0].shape[:2]
    if any(image.shape != images[0].shape for image in images):
        raise ValueError("image_grid needs images of one shape")
    rows = -(-len(images) // cols)
    grid = np.full((rows * h, cols * w, 3), fill, dtype=np.uint8)
    for index, image in enumerate(images):
        r, c = divmod(index, cols)
        grid[r * h : (r + 1) * h, c * w : (c + 1) * w] = image[..., :3]
    return grid


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)
