"""``graspfield hand``: build the open hand asset and render it.

::

    graspfield hand build                      # rebuild model/hand/assets/open_hand_right.npz
    graspfield hand render --out docs/figures  # hand_overview.png + one PNG per view
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

app = typer.Typer(help="Open hand model: build and render.", no_args_is_help=True)

SKIN_RGBA = (0.88, 0.70, 0.58, 1.0)
# Camera distance (metres) shared by every view so that sizes compare across images.
_CAMERA_DISTANCE = 0.40
_FOV_DEG = 38.0


@app.command()
def build(
    out: Annotated[Path | None, typer.Option(help="Output .npz (default: the bundled asset).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the shape and pose sampling.")] = 0,
    remesh: Annotated[bool, typer.Option(
        help="Recompute (and re-pin) the design mesh with pymeshlab; its topology depends on "
             "the process's heap layout, so the hand hash can change.")] = False,
) -> None:
    """Rebuild the open hand asset deterministically and print its hash and sizes."""
    from model.hand.build_open_hand import ASSET_PATH, main
    from model.hand.model import load_hand_model

    path = main(out or ASSET_PATH, seed=seed, remesh=remesh)
    hand = load_hand_model(path)
    stats = hand_stats(hand)
    typer.echo(f"wrote {path}")
    typer.echo(f"sha256 {hand.sha256}")
    for key, value in stats.items():
        typer.echo(f"{key}: {value}")


def hand_stats(hand) -> dict[str, str]:
    """Human-readable sizes of a hand model's rest mesh (cm, cm³)."""
    import trimesh

    v = hand.v_template.detach().double().numpy()
    mesh = trimesh.Trimesh(v, hand.faces, process=False)
    joints = hand.j_regressor.detach().double().numpy() @ v
    middle_tip = v[hand.tip_vertex_ids[2]]
    rows = (hand.vertex_parts != 1) & (v[:, 0] > 0.06) & (v[:, 0] < 0.09)
    return {
        "vertices": str(len(v)),
        "faces": str(len(hand.faces)),
        "watertight": str(bool(mesh.is_watertight)),
        "volume_cm3": f"{mesh.volume * 1e6:.1f}",
        "wrist_to_middle_tip_cm": f"{np.linalg.norm(middle_tip - joints[0]) * 100:.2f}",
        "palm_breadth_cm": f"{np.ptp(v[rows, 2]) * 100:.2f}",
    }


def _camera(target: np.ndarray, direction: np.ndarray, up: np.ndarray, size: int):
    from model.geometry.render import Camera

    direction = np.asarray(direction, dtype=np.float64)
    eye = target + _CAMERA_DISTANCE * direction / np.linalg.norm(direction)
    return Camera.look_at(eye, target, up=up, fov_deg=_FOV_DEG, width=size, height=size,
                          near=0.05, far=1.5)


def _caption(rgb: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    image = Image.fromarray(rgb)
    ImageDraw.Draw(image).text((8, 6), text, fill=(60, 60, 60))
    return np.asarray(image)


def render_views(size: int = 512) -> dict[str, np.ndarray]:
    """Rendered views of the open hand, name -> (size, size, 3) uint8.

    Rest (dorsal, palmar), fist, pinch and betas[0] = -2 / +2 (dorsal, same
    camera as the rest view, so the size change is visible).
    """
    import torch

    from model.geometry.render import Renderer, RenderMesh
    from model.hand.model import load_hand_model
    from model.hand.poses import named_pose

    hand = load_hand_model(dtype=torch.float64)

    def mesh(pose: str = "flat", beta0: float = 0.0) -> np.ndarray:
        betas = torch.zeros(1, 10, dtype=torch.float64)
        betas[0, 0] = beta0
        hand_pose = torch.as_tensor(named_pose(pose, hand))[None]
        return hand(hand_pose=hand_pose, betas=betas).vertices[0].numpy()

    rest = mesh()
    centre = 0.5 * (rest.min(axis=0) + rest.max(axis=0))
    fingers_up = np.array([1.0, 0.0, 0.0])
    # (name, vertices, view direction from the hand to the camera, image up)
    views = [
        ("rest_dorsal", rest, (0.0, 1.0, 0.0), fingers_up),
        ("rest_palmar", rest, (0.0, -1.0, 0.0), fingers_up),
        ("fist", mesh("fist"), (0.15, -0.55, -0.8), fingers_up),
        ("pinch", mesh("pinch"), (0.1, -0.45, -0.9), fingers_up),
        ("beta0_minus2", mesh(beta0=-2.0), (0.0, 1.0, 0.0), fingers_up),
        ("beta0_plus2", mesh(beta0=2.0), (0.0, 1.0, 0.0), fingers_up),
    ]
    captions = {"rest_dorsal": "rest, dorsal", "rest_palmar": "rest, palmar", "fist": "fist",
                "pinch": "pinch", "beta0_minus2": "betas[0] = -2", "beta0_plus2": "betas[0] = +2"}
    images = {}
    with Renderer() as renderer:
        for name, vertices, direction, up in views:
            target = centre if name.startswith(("rest", "beta")) else (
                0.5 * (vertices.min(axis=0) + vertices.max(axis=0)))
            # Flat albedo from TinyRenderer, shading computed here from the depth map:
            # pybullet derives vertex normals from positions when none are given,
            # which lights meshes away from the world origin wrongly.
            camera = _camera(target, np.asarray(direction), up, 2 * size)
            result = renderer.render([RenderMesh(vertices, hand.faces, SKIN_RGBA)], camera,
                                     ambient=1.0, diffuse=0.0, specular=0.0)
            shaded = _head_light(result.rgb, result.depth, camera.K)
            images[name] = _caption(_downsample2(shaded), captions[name])
    return images


def _head_light(albedo: np.ndarray, depth: np.ndarray, K: np.ndarray, ambient: float = 0.35,
                diffuse: float = 0.7) -> np.ndarray:
    """Lambert shading with a light at the camera, normals from the metric depth map."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(depth)], -1)
    points = rays * depth[..., None]
    normals = np.cross(np.gradient(points, axis=1), np.gradient(points, axis=0))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True) + 1e-12
    to_camera = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    lambert = np.abs(np.sum(normals * to_camera, axis=-1))
    shade = np.clip(ambient + diffuse * lambert, 0.0, 1.0)
    out = albedo.astype(np.float64) * shade[..., None]
    background = depth <= 0
    out[background] = albedo[background]
    return np.clip(out, 0, 255).astype(np.uint8)


def _downsample2(rgb: np.ndarray) -> np.ndarray:
    """2x2 box filter (anti-aliasing of a render made at twice the size)."""
    h, w = rgb.shape[0] // 2 * 2, rgb.shape[1] // 2 * 2
    blocks = rgb[:h, :w].astype(np.float64).reshape(h // 2, 2, w // 2, 2, 3)
    return blocks.mean(axis=(1, 3)).round().astype(np.uint8)


@app.command()
def render(
    out: Annotated[Path, typer.Option(help="Output folder for the PNGs.")] = Path("docs/figures"),
    size: Annotated[int, typer.Option(min=64, max=2048, help="Pixels per view (square).")] = 512,
) -> None:
    """Render the open hand (rest dorsal/palmar, fist, pinch, betas[0] = ±2) to PNGs."""
    from model.geometry.render import image_grid, save_png

    out.mkdir(parents=True, exist_ok=True)
    images = render_views(size)
    for name, rgb in images.items():
        save_png(out / f"hand_{name}.png", rgb)
    save_png(out / "hand_overview.png", image_grid(list(images.values()), cols=3))
    typer.echo(f"wrote {len(images) + 1} images to {out}")
