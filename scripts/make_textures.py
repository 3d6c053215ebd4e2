"""Write the project's own textures (phrit.layer.texture) in the template's UV layout:
``<out>/checker.png`` (a UV checkerboard) and ``<out>/skin.png`` (the painted skin).

    python scripts/make_textures.py --out data/textures [--size 512]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from phrit.layer.texture import checkerboard, painted_skin, write_png


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/textures", help="output folder")
    parser.add_argument("--size", type=int, default=512, help="image side in pixels (512)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, image in (("checker", checkerboard(args.size)), ("skin", painted_skin(args.size))):
        path = write_png(out / f"{name}.png", image)
        print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
