"""Comparison-sheet layout: rendered cells in a grid (columns = methods, rows = frames), a title row and
the ``compare`` metrics table of each method under its column, plus the chooser of the frames where the
methods differ most.

Pure functions on images (``(H, W, 3)`` uint8 arrays), text and per-frame numbers: nothing here renders
or reads USD, so the layout is tested without a renderer. The job that fills the cells is
:mod:`warpdeform.jobs.sheet`. Text is drawn with PIL's own bundled font (``ImageFont.load_default``), so
no system font is needed on a farm node.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from warpdeform.quality.compare import SUMMARY_ROWS

__all__ = [
    "SheetImage",
    "SheetLayout",
    "choose_frames",
    "compose_sheet",
    "format_cell",
    "frame_differences",
    "method_table",
    "text_height",
]

BACKGROUND = (255, 255, 255)
TEXT = (20, 20, 20)
MUTED = (110, 110, 110)
RULE = (200, 200, 200)

TITLE_FONT_PX = 16
HEADER_FONT_PX = 14
TABLE_FONT_PX = 11
LINE_GAP_PX = 3
PAD_PX = 8
GAP_PX = 2
"""White space between cells, so neighbouring renders never read as one picture."""


def _font(size: int):
    """PIL's bundled FreeType font at ``size`` px (Pillow >= 10.1); the fixed bitmap font otherwise."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one size only
        return ImageFont.load_default()


def _line_height(size: int) -> int:
    return size + LINE_GAP_PX


def text_height(line_count: int, size: int = TABLE_FONT_PX) -> int:
    """Pixels taken by ``line_count`` lines of ``size`` px text, padding included."""
    return 2 * PAD_PX + line_count * _line_height(size)


# ---------------------------------------------------------------------------------------------- frames


def frame_differences(posed: dict[str, np.ndarray]) -> np.ndarray:
    """How much the methods differ at each frame: the largest distance between the same vertex under
    any two methods, ``max over pairs (a, b), vertices v of |p_a(v) - p_b(v)|`` (scene units).

    Every pair counts, not only pairs with ``lbs``, so the measure needs no reference method and works
    for any two or more methods.

    Args:
        posed: method -> (frame_count, vertex_count, 3) positions, the same frames and vertices for each.

    Returns:
        (frame_count,) float64; zeros with fewer than two methods.
    """
    arrays = [np.asarray(p, np.float64) for p in posed.values()]
    if not arrays:
        return np.zeros(0)
    out = np.zeros(arrays[0].shape[0])
    for i in range(len(arrays)):
        for j in range(i + 1, len(arrays)):
            distance = np.linalg.norm(arrays[i] - arrays[j], axis=-1)
            if distance.shape[-1]:
                out = np.maximum(out, distance.max(axis=-1))
    return out


def choose_frames(differences, count: int = 3) -> list[int]:
    """Indices of the ``count`` frames where the methods differ most, in increasing frame order.

    Greedy, largest difference first (on a tie the earlier frame): a frame is taken unless it lies within
    ``frame_count // (2 count)`` frames of one already taken, so a long animation shows different
    moments rather than three neighbouring frames of one plateau (a walk: three strides, not one). When
    the spacing leaves fewer than ``count`` frames, the largest remaining frames fill in. Short ranges
    (``frame_count < 2 count``) have no spacing: simply the ``count`` largest.

    Args:
        differences: (frame_count,) per-frame difference (:func:`frame_differences`); NaN counts as 0.
        count: how many frames (at most ``frame_count``).
    """
    d = np.nan_to_num(np.asarray(differences, np.float64).reshape(-1), nan=0.0)
    n = len(d)
    if n == 0 or count <= 0:
        return []
    count = min(count, n)
    spacing = n // (2 * count)
    order = np.lexsort((np.arange(n), -d))  # last key is primary: larger first, earlier on a tie
    chosen: list[int] = []
    for i in order:
        if all(abs(int(i) - c) > spacing for c in chosen):
            chosen.append(int(i))
            if len(chosen) == count:
                break
    for i in order:
        if len(chosen) == count:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    return sorted(chosen)


# ---------------------------------------------------------------------------------------------- tables


def format_cell(value, unit: str) -> str:
    """One value of the ``compare`` table, as :func:`warpdeform.quality.format_table` writes it."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return f"{int(value):d}"
    if unit == "%":
        return f"{value:+.2f}%"
    if unit == "deg":
        return f"{value:.1f}"
    return f"{value:.4f}"


def method_table(report: dict, method: str) -> list[tuple[str, str]]:
    """The ``compare`` table's column of ``method`` as (label, value) lines, every mesh of the report
    in turn: a mesh line (value ``""``), the :data:`~warpdeform.quality.compare.SUMMARY_ROWS` and the
    worst zone. ``report`` is :func:`warpdeform.jobs.compare`'s dict."""
    lines: list[tuple[str, str]] = []
    for mesh in report["meshes"]:
        summary = mesh["methods"].get(method)
        if summary is None:
            continue
        lines.append((f"{os.path.basename(mesh['path'])}  ({mesh['points']} points, binding {mesh['binding']})", ""))
        for key, label, unit in SUMMARY_ROWS:
            lines.append((label, format_cell(summary["summary"].get(key, math.nan), unit)))
        worst = summary.get("worst_zone")
        if worst:
            lines.append(("worst zone", f"{worst['joint'].rsplit('/', 1)[-1]} at {worst['time']:g}"))
    return lines


# ---------------------------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class SheetLayout:
    """Where everything sits on a sheet, in pixels (x right, y down, boxes as (x0, y0, x1, y1), x1/y1
    exclusive)."""

    columns: int
    rows: int
    cell_width: int
    cell_height: int
    title_height: int
    header_height: int
    table_height: int
    gap: int = GAP_PX

    @property
    def width(self) -> int:
        return self.columns * self.cell_width + (self.columns + 1) * self.gap

    @property
    def grid_top(self) -> int:
        return self.title_height + self.header_height

    @property
    def table_top(self) -> int:
        return self.grid_top + self.rows * (self.cell_height + self.gap) + self.gap

    @property
    def height(self) -> int:
        return self.table_top + self.table_height

    def cell_box(self, row: int, column: int) -> tuple[int, int, int, int]:
        x0 = self.gap + column * (self.cell_width + self.gap)
        y0 = self.grid_top + self.gap + row * (self.cell_height + self.gap)
        return x0, y0, x0 + self.cell_width, y0 + self.cell_height

    def header_box(self, column: int) -> tuple[int, int, int, int]:
        x0 = self.gap + column * (self.cell_width + self.gap)
        return x0, self.title_height, x0 + self.cell_width, self.grid_top

    def table_box(self, column: int) -> tuple[int, int, int, int]:
        x0 = self.gap + column * (self.cell_width + self.gap)
        return x0, self.table_top, x0 + self.cell_width, self.height


@dataclass
class SheetImage:
    image: np.ndarray
    """(height, width, 3) uint8."""
    layout: SheetLayout


def _fit(draw, text: str, font, width: float) -> str:
    """``text`` cut with an ellipsis to at most ``width`` pixels (a long mesh path or label must not run
    into the next column)."""
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "...", font=font) > width:
        text = text[:-1]
    return text + "..."


def compose_sheet(
    cells: list[list[np.ndarray]],
    *,
    title: str,
    column_titles: list[str],
    row_titles: list[str],
    tables: list[list[tuple[str, str]]],
    subtitle: str = "",
) -> SheetImage:
    """Lay the rendered cells out as a sheet.

    Args:
        cells: ``cells[row][column]``, each (cell_height, cell_width, 3) uint8, all the same size.
        title: the title row's first line (the input's name).
        column_titles: one per column (the methods), drawn above the column.
        row_titles: one per row (the frame, ``t = 12``), drawn in each cell's top-left corner.
        tables: one per column, (label, value) lines (:func:`method_table`) drawn under the column;
            a line with value ``""`` is a heading.
        subtitle: the title row's second line (the frame times), in grey.

    Returns:
        the sheet and its :class:`SheetLayout`.

    Raises:
        ValueError: no cells, ragged rows, cells of different sizes or titles/tables that do not match.
    """
    from PIL import Image, ImageDraw

    rows = len(cells)
    if rows == 0 or not cells[0]:
        raise ValueError("compose_sheet: no cells")
    columns = len(cells[0])
    if any(len(row) != columns for row in cells):
        raise ValueError("compose_sheet: every row needs the same number of cells")
    shape = np.asarray(cells[0][0]).shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"compose_sheet: cells must be (H, W, 3), got {shape}")
    if any(np.asarray(c).shape != shape for row in cells for c in row):
        raise ValueError("compose_sheet: every cell needs the same size")
    if len(column_titles) != columns or len(tables) != columns or len(row_titles) != rows:
        raise ValueError("compose_sheet: one title per column and row and one table per column")
    table_lines = max((len(t) for t in tables), default=0)
    layout = SheetLayout(
        columns=columns, rows=rows, cell_width=int(shape[1]), cell_height=int(shape[0]),
        title_height=text_height(2 if subtitle else 1, TITLE_FONT_PX),
        header_height=_line_height(HEADER_FONT_PX) + PAD_PX,
        table_height=text_height(table_lines, TABLE_FONT_PX) if table_lines else 0,
    )
    sheet = Image.new("RGB", (layout.width, layout.height), BACKGROUND)
    for r, row in enumerate(cells):
        for c, cell in enumerate(row):
            x0, y0, _, _ = layout.cell_box(r, c)
            sheet.paste(Image.fromarray(np.ascontiguousarray(cell, dtype=np.uint8)), (x0, y0))
    draw = ImageDraw.Draw(sheet)
    title_font, header_font, table_font = _font(TITLE_FONT_PX), _font(HEADER_FONT_PX), _font(TABLE_FONT_PX)
    draw.text((PAD_PX, PAD_PX), _fit(draw, title, title_font, layout.width - 2 * PAD_PX), fill=TEXT, font=title_font)
    if subtitle:
        draw.text((PAD_PX, PAD_PX + _line_height(TITLE_FONT_PX)),
                  _fit(draw, subtitle, title_font, layout.width - 2 * PAD_PX), fill=MUTED, font=title_font)
    for c, name in enumerate(column_titles):
        x0, y0, x1, _ = layout.header_box(c)
        width = draw.textlength(name, font=header_font)
        draw.text(((x0 + x1 - width) / 2, y0 + PAD_PX // 2), name, fill=TEXT, font=header_font)
    for r, name in enumerate(row_titles):
        for c in range(columns):
            x0, y0, x1, _ = layout.cell_box(r, c)
            draw.text((x0 + PAD_PX // 2, y0 + PAD_PX // 2), _fit(draw, name, table_font, x1 - x0 - PAD_PX),
                      fill=MUTED, font=table_font)
    for c, lines in enumerate(tables):
        x0, y0, x1, _ = layout.table_box(c)
        if c:
            draw.line([(x0 - layout.gap, y0 + PAD_PX), (x0 - layout.gap, layout.height - PAD_PX)], fill=RULE)
        y = y0 + PAD_PX
        for label, value in lines:
            right = x1 - PAD_PX
            value_width = draw.textlength(value, font=table_font) if value else 0.0
            if value:
                draw.text((right - value_width, y), value, fill=TEXT, font=table_font)
            room = right - (x0 + PAD_PX) - value_width - (PAD_PX if value else 0)
            draw.text((x0 + PAD_PX, y), _fit(draw, label, table_font, room), fill=TEXT if not value else MUTED,
                      font=table_font)
            y += _line_height(TABLE_FONT_PX)
    return SheetImage(np.asarray(sheet, dtype=np.uint8), layout)
