"""Render settings: resolution, pixel filter, colour management, frame, motion blur."""

from __future__ import annotations

from lightspeed.compiler.scene import RenderSettings

from .context import ExportContext


def read_render_settings(ctx: ExportContext) -> RenderSettings:
    """The evaluated scene's render settings (Cycles' pixel filter when it is there)."""
    sc = ctx.scene_eval
    r = sc.render
    cycles = getattr(sc, "cycles", None)
    rs = RenderSettings(
        resolution_x=int(r.resolution_x),
        resolution_y=int(r.resolution_y),
        resolution_percentage=int(r.resolution_percentage),
        pixel_aspect_x=float(r.pixel_aspect_x),
        pixel_aspect_y=float(r.pixel_aspect_y),
        film_transparent=bool(r.film_transparent),
        view_transform=sc.view_settings.view_transform,
        look=sc.view_settings.look,
        exposure=float(sc.view_settings.exposure),
        gamma=float(sc.view_settings.gamma),
        display_device=sc.display_settings.display_device,
        frame=int(sc.frame_current),
        fps=float(r.fps) / float(r.fps_base),
        use_motion_blur=bool(r.use_motion_blur),
    )
    if cycles is not None:
        rs.filter_type = cycles.pixel_filter_type
        rs.filter_width = float(cycles.filter_width)
        rs.samples = int(cycles.samples)
    else:
        ctx.diag.append("render: Cycles settings unavailable; default pixel filter used")
    return rs
