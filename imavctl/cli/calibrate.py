"""``imavctl calibrate``: a camera calibration file from views of a ChArUco board (OpenCV)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import typer

from imavctl.cli.common import cli_errors, stdout
from imavctl.errors import UsageError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}


@cli_errors
def calibrate(
    source: Path = typer.Argument(
        ..., help="A folder of images of the board, or a video file (every --every-th frame)."
    ),
    charuco: str = typer.Option(
        ..., "--charuco", help="Board squares as COLSxROWS, e.g. 7x5 (chessboard squares)."
    ),
    square_m: float = typer.Option(..., "--square-m", help="Side of a chessboard square (m)."),
    marker_m: float = typer.Option(..., "--marker-m", help="Side of an ArUco marker (m)."),
    dictionary: str = typer.Option(
        "DICT_4X4_50", "--dictionary", help="OpenCV ArUco dictionary of the board."
    ),
    every: int = typer.Option(10, "--every", min=1, help="Video: use every N-th frame."),
    out: Path = typer.Option(..., "--out", help="The calibration TOML to write."),
) -> None:
    """Calibrate a camera (intrinsics, distortion) from a ChArUco board; prints the RMS reprojection error."""
    from imavctl.config import parse_model
    from imavctl.platform.calibration import CharucoBoardSpec, calibrate_charuco

    match = re.fullmatch(r"(\d+)x(\d+)", charuco)
    if match is None:
        raise UsageError(f"--charuco must be COLSxROWS (e.g. 7x5), not {charuco!r}")
    spec = parse_model(
        CharucoBoardSpec,
        {
            "squares_x": int(match.group(1)),
            "squares_y": int(match.group(2)),
            "square_m": square_m,
            "marker_m": marker_m,
            "dictionary": dictionary,
        },
        "command line",
    )
    if not source.exists():
        raise UsageError(f"{source}: no such folder or video file")
    text = (
        f"imavctl calibrate --charuco {charuco} --square-m {square_m} --marker-m {marker_m} "
        f"--dictionary {dictionary} {source.name}"
    )
    calibration, views = calibrate_charuco(_images(source, every), spec, source=text)
    out.write_text(calibration.to_toml())
    k = calibration.K
    stdout.print(
        f"{views} views, {calibration.width_px}x{calibration.height_px} px: "
        f"fx {k[0][0]:.1f} fy {k[1][1]:.1f} cx {k[0][2]:.1f} cy {k[1][2]:.1f}; "
        f"distortion {', '.join(f'{d:.4f}' for d in calibration.distortion)}"
    )
    stdout.print(
        f"RMS reprojection error {calibration.reprojection_error_px:.3f} px -> {out}",
        markup=False,
    )


def _images(source: Path, every: int) -> Iterator:
    import cv2

    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise UsageError(f"{source}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))})")
        for path in files:
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise UsageError(f"{path}: not a readable image")
            yield image
        return
    import av

    try:
        with av.open(str(source)) as container:
            for k, frame in enumerate(container.decode(video=0)):
                if k % every == 0:
                    yield frame.to_ndarray(format="gray")
    except av.error.FFmpegError as error:
        raise UsageError(f"{source}: not a readable video ({error})") from None
