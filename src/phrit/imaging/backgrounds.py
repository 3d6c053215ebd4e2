"""Backgrounds, occluders and camera post-processing for the rendered hand images.

All images are (H, W, 3) float sRGB in [0, 1]; masks (H, W) bool.

Backgrounds (:class:`Backgrounds`), one of four kinds:

* ``plain``: a random colour with a linear gradient, vignetting and sensor noise.
* ``green_screen``: FreiHAND's capture set-up: a green cloth, unevenly lit, with folds.
* ``photo``: a random crop (scale, position, flip, colour) of a photograph that ships with
  scikit-image (``skimage/data/*.png|jpg``; read from the package folder with PIL, so nothing
  is ever downloaded), defocused a little; grey ones tinted.
* ``clutter``: a procedural table-top: rectangles, ellipses, stripes and lines in random
  colours over a gradient, blurred by a random depth of field.

:func:`add_occluders` paints 1-2 objects (ellipses or rounded boxes with shading) over part of
the hand and removes them from the mask. :func:`camera_effects` applies Gaussian blur, colour
jitter (brightness, contrast, saturation, white balance, gamma) and sensor noise, as
FreiHAND's post-processed versions vary; JPEG compression happens when the image is written
(quality drawn per image).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

__all__ = [
    "BACKGROUND_KINDS",
    "Backgrounds",
    "add_occluders",
    "camera_effects",
    "composite",
    "skimage_photos",
]

BACKGROUND_KINDS = ("plain", "green_screen", "photo", "clutter")
#: Photographs shipped inside scikit-image's package folder (no download).
SKIMAGE_PHOTOS = (
    "astronaut.png",
    "brick.png",
    "camera.png",
    "chelsea.png",
    "coffee.png",
    "coins.png",
    "grass.png",
    "gravel.png",
    "hubble_deep_field.jpg",
    "ihc.png",
    "moon.png",
    "motorcycle_left.png",
    "page.png",
    "rocket.jpg",
    "text.png",
    "color.png",
    "retina.jpg",
)


def skimage_photos() -> list[Path]:
    """The photographs of :data:`SKIMAGE_PHOTOS` present in the installed scikit-image."""
    try:
        import skimage.data
    except ImportError:
        return []
    folder = Path(skimage.data.__file__).parent
    return [folder / n for n in SKIMAGE_PHOTOS if (folder / n).is_file()]


def _load_photo(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        img = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    return img


def _resize(img: np.ndarray, height: int, width: int) -> np.ndarray:
    from PIL import Image

    out = Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8)).resize(
        (width, height), Image.BILINEAR
    )
    return np.asarray(out, dtype=np.float32) / 255.0


def _low_frequency(rng: np.random.Generator, h: int, w: int, scale: float) -> np.ndarray:
    """(h, w) smooth noise in about [-1, 1], features ~``scale`` of the image."""
    g = rng.normal(size=(max(2, int(h / (scale * h) + 2)), max(2, int(w / (scale * w) + 2))))
    return np.clip(
        _resize(np.repeat((g[..., None] * 0.25 + 0.5), 3, 2), h, w)[..., 0] * 4 - 2, -1, 1
    )


class Backgrounds:
    """Draws backgrounds of the four kinds; the photographs are loaded once."""

    def __init__(self, photos: list[Path] | None = None):
        paths = skimage_photos() if photos is None else list(photos)
        self.photos = [_load_photo(p) for p in paths]

    def sample(self, rng: np.random.Generator, kind: str, height: int, width: int) -> np.ndarray:
        if kind not in BACKGROUND_KINDS:
            raise ValueError(f"background kind: expected one of {BACKGROUND_KINDS}, got {kind!r}")
        if kind == "photo" and not self.photos:
            kind = "clutter"
        return np.clip(getattr(self, f"_{kind}")(rng, height, width), 0.0, 1.0)

    @staticmethod
    def _gradient(rng, h, w, c0, c1) -> np.ndarray:
        ang = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
        t = np.clip((np.cos(ang) * xx + np.sin(ang) * yy) * rng.uniform(0.5, 1.5), 0, 1)
        return c0 + t[..., None] * (c1 - c0)

    @staticmethod
    def _vignette(img, rng, strength) -> np.ndarray:
        h, w = img.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2
        return img * (1 - strength * r2 * 2)[..., None]

    def _plain(self, rng, h, w):
        c0 = rng.uniform(0.05, 0.95, 3)
        c1 = np.clip(c0 * rng.uniform(0.6, 1.3) + rng.normal(0, 0.05, 3), 0, 1)
        img = self._gradient(rng, h, w, c0, c1)
        return self._vignette(img, rng, rng.uniform(0, 0.5)) + rng.normal(0, 0.01, (h, w, 3))

    def _green_screen(self, rng, h, w):
        green = np.array([rng.uniform(0.05, 0.3), rng.uniform(0.5, 0.85), rng.uniform(0.1, 0.4)])
        light = 1.0 + 0.25 * _low_frequency(rng, h, w, rng.uniform(0.3, 0.8))
        yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
        ang, f = rng.uniform(0, np.pi), rng.uniform(6, 20)
        folds = 1.0 + 0.05 * np.sin(f * (np.cos(ang) * xx + np.sin(ang) * yy) * 2 * np.pi)
        img = green * (light * folds)[..., None]
        return self._vignette(img, rng, rng.uniform(0.1, 0.5)) + rng.normal(0, 0.01, (h, w, 3))

    def _photo(self, rng, h, w):
        src = self.photos[int(rng.integers(len(self.photos)))]
        sh, sw = src.shape[:2]
        frac = rng.uniform(0.3, 1.0)
        ch = max(8, int(min(sh, sw * h / w) * frac))
        cw = max(8, int(ch * w / h))
        y0 = int(rng.integers(0, max(1, sh - ch + 1)))
        x0 = int(rng.integers(0, max(1, sw - cw + 1)))
        crop = src[y0 : y0 + ch, x0 : x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        img = _resize(crop, h, w)
        if np.ptp(img.reshape(-1, 3).mean(0)) < 1e-3 and np.allclose(img[..., 0], img[..., 1]):
            img = img * rng.uniform(0.5, 1.0, 3)  # a grey photograph: tint it
        img = img * rng.uniform(0.6, 1.2) + rng.normal(0, 0.03, 3)
        sigma = rng.uniform(0, 2.0)
        return gaussian_filter(img, (sigma, sigma, 0)) if sigma > 0.3 else img

    def _clutter(self, rng, h, w):
        from PIL import Image, ImageDraw, ImageFilter

        base = self._gradient(rng, h, w, rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3))
        im = Image.fromarray((np.clip(base, 0, 1) * 255).astype(np.uint8))
        draw = ImageDraw.Draw(im)
        for _ in range(int(rng.integers(6, 25))):
            col = tuple(int(x) for x in rng.integers(0, 256, 3))
            cx, cy = rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * h
            sx, sy = rng.uniform(0.03, 0.4) * w, rng.uniform(0.03, 0.4) * h
            box = (cx - sx, cy - sy, cx + sx, cy + sy)
            kind = rng.integers(4)
            if kind == 0:
                draw.ellipse(box, fill=col)
            elif kind == 1:
                draw.rectangle(box, fill=col)
            elif kind == 2:  # stripes
                step = rng.uniform(3, 12)
                x = box[0]
                while x < box[2]:
                    draw.rectangle((x, box[1], x + step / 2, box[3]), fill=col)
                    x += step
            else:
                ang = rng.uniform(0, np.pi)
                dx, dy = np.cos(ang) * w, np.sin(ang) * h
                draw.line(
                    (cx - dx, cy - dy, cx + dx, cy + dy), fill=col, width=int(rng.integers(1, 5))
                )
        im = im.filter(ImageFilter.GaussianBlur(rng.uniform(0.5, 3.0)))
        img = np.asarray(im, dtype=np.float32) / 255.0
        return img + rng.normal(0, 0.01, (h, w, 3)).astype(np.float32)


def composite(foreground: np.ndarray, alpha: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``alpha fg + (1 - alpha) bg`` of (H, W, 3) images and (H, W) coverage."""
    return alpha[..., None] * foreground + (1.0 - alpha[..., None]) * background


def add_occluders(
    image: np.ndarray, mask: np.ndarray, rng: np.random.Generator, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Paint ``count`` objects over parts of the hand's bounding box; returns the image and
    the mask with the occluded pixels removed."""
    if count <= 0 or not mask.any():
        return image, mask
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img, m = image.copy(), mask.copy()
    for _ in range(count):
        cx = rng.uniform(xs.min(), xs.max())
        cy = rng.uniform(ys.min(), ys.max())
        size = rng.uniform(0.12, 0.35) * max(np.ptp(xs) + 1, np.ptp(ys) + 1)
        ang = rng.uniform(0, np.pi)
        u = (np.cos(ang) * (xx - cx) + np.sin(ang) * (yy - cy)) / size
        v = (-np.sin(ang) * (xx - cx) + np.cos(ang) * (yy - cy)) / (size * rng.uniform(0.3, 1))
        shape = u**2 + v**2 < 1 if rng.random() < 0.5 else np.maximum(np.abs(u), np.abs(v)) < 1
        col = rng.uniform(0.05, 0.95, 3)
        shade = 1.0 - 0.3 * np.clip(u * 0.5 + v * 0.5, -1, 1)
        img = np.where(shape[..., None], col * shade[..., None], img)
        m &= ~shape
    return img, m


def camera_effects(
    image: np.ndarray, rng: np.random.Generator, strength: float = 1.0
) -> np.ndarray:
    """Blur, colour jitter and noise (module docstring), scaled by ``strength`` in [0, 1]."""
    img = np.asarray(image, dtype=np.float32)
    if rng.random() < 0.35 * strength:
        s = rng.uniform(0.3, 1.3)
        img = gaussian_filter(img, (s, s, 0))
    b = 1.0 + strength * rng.uniform(-0.25, 0.25)
    c = 1.0 + strength * rng.uniform(-0.25, 0.25)
    sat = 1.0 + strength * rng.uniform(-0.4, 0.3)
    wb = 1.0 + strength * rng.uniform(-0.08, 0.08, 3)
    grey = img.mean(axis=2, keepdims=True)
    img = grey + sat * (img - grey)
    img = (img - 0.5) * c + 0.5
    img = img * (b * wb).astype(np.float32)
    img = np.clip(img, 0, 1) ** np.float32(1.0 + strength * rng.uniform(-0.2, 0.2))
    noise = rng.standard_normal(img.shape, dtype=np.float32)
    img = img + np.float32(strength * rng.uniform(0.0, 0.03)) * noise
    return np.clip(img, 0.0, 1.0)
