"""Regenerate docs/templates.png (all 47 templates): python docs/make_template_figure.py"""
from pathlib import Path

from heightmesh.templates import draw_templates

if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "templates.png"
    draw_templates(str(out))
    print(f"wrote {out}")
