"""
A top-down video of a MuJoCo run, rendered offscreen with MuJoCo's own renderer (no ROS).

``video_file`` ending in ``.mp4`` is encoded with imageio's ffmpeg (``imageio-ffmpeg``
ships the binary); any other name is a folder that gets one PNG per frame
(``frame_00000.png`` ...).  Frames are taken every ``every`` steps (25 frames per simulated
second by default).  Each frame shows what a person watching wants to see, drawn over
MuJoCo's picture (:class:`Overlay`, Pillow): each robot's number, its controlled point's
trail over the last ten seconds, the six current edges coloured by their distance error,
the target shape at its best rigid placement on the robots (dashed), the safety radius D/2
around each controlled point where the filter is on (two circles touch when a pair is at
D), and the time and the largest distance error.  The camera follows the formation: it
frames the robots and the placed target with a margin, moving and zooming smoothly.  Where
no offscreen GL is available (no EGL, no OSMesa) :class:`VideoError` says so in one line;
the simulator then runs without a video.  With Mesa's software EGL (llvmpipe) a frame costs
about 0.2 s on two busy cores: leave videos off for measurements.
"""

from __future__ import annotations

from collections import deque
import math
import os

from k4_formation_agent.core.geometry import classical_mds, distance_errors, EDGES
import numpy as np

__all__ = ['best_placement', 'make_video', 'open_video', 'Overlay', 'Video', 'VideoError']

#: The robots' colours (as mujoco_world paints them), RGB 0-255, robots 1..4.
COLOURS = ((31, 120, 181), (255, 128, 13), (43, 161, 43), (214, 38, 41))
#: Seconds of trail behind each controlled point.
TRAIL_S = 10.0


class VideoError(RuntimeError):
    """The video cannot be made here (one line: no offscreen GL, or no encoder)."""


def best_placement(points: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """
    Place the target shape on ``points`` ``(4, 2)`` [m; world]; return ``(4, 2)`` [m; world].

    The rigid motion (rotation, reflection, translation) of the shape with squared distances
    ``d2`` (edge order) that is closest to the points in the least-squares sense (Kabsch).
    """
    q = classical_mds(np.asarray(d2, dtype=float))
    q = q - q.mean(axis=0)
    c = points.mean(axis=0)
    u, _, vt = np.linalg.svd(q.T @ (points - c))
    rot = u @ vt                                  # reflection allowed: the shape is unsigned
    return q @ rot + c


class Overlay:
    """
    What is drawn over each frame, and the camera that follows the formation.

    :param d2: the desired squared distances ``(6,)`` [m^2].
    :param safety_distance: D [m] (0: the filter is off, no circles).
    :param dt: the step [s]; ``every``: steps between frames (the trail's length).
    :param min_span: the smallest view height [m] (the camera never zooms in further).
    """

    def __init__(self, d2, safety_distance: float, dt: float, every: int,
                 min_span: float) -> None:
        self.d2 = np.asarray(d2, dtype=float)
        self.d = np.sqrt(self.d2)
        self.safety_distance = float(safety_distance)
        self.dt, self.every = float(dt), int(every)
        self.min_span = float(min_span)
        self.trail: deque[np.ndarray] = deque(maxlen=max(2, int(TRAIL_S / (dt * every))))
        self.centre: np.ndarray | None = None
        self.span = 0.0

    def camera(self, robots: np.ndarray, points: np.ndarray, aspect: float,
               target: np.ndarray | None = None) -> tuple:
        """
        Return the view ``(centre (2,), height [m])`` for this frame, smoothed.

        ``target``: the placed target shape ``(4, 2)``, if the caller has it already.
        """
        if target is None:
            target = best_placement(points, self.d2)
        pts = np.vstack([robots, points, target])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = (lo + hi) / 2
        span = max(self.min_span, 1.35 * max(hi[1] - lo[1], (hi[0] - lo[0]) / aspect) + 0.6)
        if self.centre is None:
            self.centre, self.span = centre, span
        else:                                       # follow, without jumps
            self.centre = self.centre + 0.15 * (centre - self.centre)
            grow = span > self.span                 # zoom out at once, in slowly
            self.span = span if grow else self.span + 0.05 * (span - self.span)
        return self.centre.copy(), self.span

    def draw(self, image: np.ndarray, points: np.ndarray, robots: np.ndarray, step: int,
             centre: np.ndarray, span: float, target: np.ndarray | None = None) -> np.ndarray:
        """Draw on ``image`` ``(H, W, 3)`` uint8 (the view of height ``span`` at ``centre``)."""
        from PIL import Image, ImageDraw, ImageFont   # deferred for start-up: videos only
        h, w = image.shape[:2]
        scale = h / span                       # [px/m] on the floor (x right, y up)

        def px(p) -> tuple[float, float]:
            return (w / 2 + (p[0] - centre[0]) * scale, h / 2 - (p[1] - centre[1]) * scale)

        self.trail.append(points.copy())
        pic = Image.fromarray(image)
        draw = ImageDraw.Draw(pic, 'RGBA')
        font = ImageFont.load_default(size=max(11, h // 32))
        if target is None:
            target = best_placement(points, self.d2)
        for i, j in EDGES:                     # the target shape, dashed
            _dashed(draw, px(target[i]), px(target[j]), (90, 90, 90, 200))
        for a, p in enumerate(target):        # each robot's place in it, numbered
            x, y = px(p)
            draw.ellipse([x - 5, y - 5, x + 5, y + 5], outline=(90, 90, 90, 220), width=2)
            draw.text((x + 7, y + 2), str(a + 1), fill=(90, 90, 90, 230), font=font)
        err = distance_errors(points, self.d2)
        for k, (i, j) in enumerate(EDGES):     # the current edges, green to red by |error|
            r = min(1.0, abs(err[k]) / (0.25 * self.d[k]))
            colour = (int(40 + 200 * r), int(170 * (1 - r) + 40), 60, 230)
            draw.line([px(points[i]), px(points[j])], fill=colour, width=3)
        trail = np.array(self.trail)
        for a in range(4):                     # trails, fading
            for t in range(1, len(trail)):
                alpha = int(200 * t / len(trail))
                draw.line([px(trail[t - 1, a]), px(trail[t, a])],
                          fill=(*COLOURS[a], alpha), width=2)
        if self.safety_distance > 0:           # D/2 around each point: touching = at D
            rad = self.safety_distance / 2 * scale
            for a, p in enumerate(points):
                x, y = px(p)
                draw.ellipse([x - rad, y - rad, x + rad, y + rad],
                             outline=(*COLOURS[a], 170), width=2)
        for a, (p, c) in enumerate(zip(points, robots)):
            x, y = px(p)
            draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=(0, 0, 0, 255))
            rx, ry = px(c)
            box = draw.textbbox((rx + 10, ry - 26), str(a + 1), font=font)
            draw.rectangle([box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2],
                           fill=(255, 255, 255, 220), outline=(*COLOURS[a], 255))
            draw.text((rx + 10, ry - 26), str(a + 1), fill=(*COLOURS[a], 255), font=font)
        hud = (f't = {step * self.dt:6.2f} s   max |distance error| = '
               f'{float(np.max(np.abs(err))):.3g} m   view {span:.1f} m')
        draw.rectangle([0, 0, w, font.size + 8], fill=(255, 255, 255, 210))
        draw.text((6, 4), hud, fill=(0, 0, 0, 255), font=font)
        legend = ('dashed: the target shape, numbered places; edges green to red by error; '
                  'trails 10 s' + ('; circles D/2' if self.safety_distance else ''))
        draw.text((6, h - font.size - 6), legend, fill=(50, 50, 50, 255), font=font)
        return np.asarray(pic)


def _dashed(draw, a, b, fill, dash: float = 8.0) -> None:
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    n = max(1, int(length / dash))
    for k in range(0, n, 2):
        t0, t1 = k / n, min(1.0, (k + 1) / n)
        draw.line([(a[0] + t0 * (b[0] - a[0]), a[1] + t0 * (b[1] - a[1])),
                   (a[0] + t1 * (b[0] - a[0]), a[1] + t1 * (b[1] - a[1]))], fill=fill, width=2)


class Video:
    """
    Frames of ``world`` (a :class:`.mujoco_world.MujocoWorld`) into ``path``.

    :param overlay: what is drawn and how the camera follows (:class:`Overlay`).
    :param fps: frames per second of the file (simulated time: one frame every ``every``
        steps of ``dt``).
    """

    def __init__(self, world, path: str, overlay: Overlay, every: int, fps: float) -> None:
        self.path, self.every = path, max(1, int(every))
        self.overlay = overlay
        self.frames = 0
        self._world = world
        try:
            self._renderer = world.renderer()
        except Exception as err:   # noqa: B902 - GL set-up fails in many ways; one line out
            raise VideoError(f'video_file: no offscreen rendering here ({_first(err)}); '
                             'the run goes on without a video') from None
        self._mp4 = path.endswith('.mp4')
        if self._mp4:
            try:
                import imageio.v2 as iio      # deferred for start-up: only videos need it
                self._writer = iio.get_writer(path, fps=fps, macro_block_size=8)
            except Exception as err:   # noqa: B902 - a missing encoder: one line out
                raise VideoError(f'video_file: cannot write {path!r} ({_first(err)})') from None
        else:
            os.makedirs(path, exist_ok=True)
            self._writer = None

    def step(self, k: int) -> None:
        """Take step ``k``'s frame if it is one of every ``every``."""
        if k % self.every:
            return
        w = self._world
        aspect = self._renderer.width / self._renderer.height
        target = best_placement(w.p, self.overlay.d2)     # once: the camera frames it too
        centre, span = self.overlay.camera(w.robots, w.p, aspect, target)
        # the free camera's view height at the floor is 2 distance tan(fovy / 2)
        distance = span / (2.0 * math.tan(math.radians(float(w.model.vis.global_.fovy)) / 2))
        image = w.frame(self._renderer, distance, centre)
        image = self.overlay.draw(image, w.p, w.robots, k, centre, span, target)
        if self._mp4:
            self._writer.append_data(image)
        else:
            import imageio.v2 as iio          # deferred for start-up: only videos need it
            iio.imwrite(os.path.join(self.path, f'frame_{self.frames:05d}.png'), image)
        self.frames += 1

    def close(self) -> None:
        """Finish the file (the frames taken so far are kept)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._renderer.close()


def _first(err: Exception) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def make_video(world, cfg, path: str) -> Video:
    """Open a video of ``world`` at ``path``: 25 frames per simulated second, the overlay."""
    every = max(1, round(1.0 / (25.0 * cfg.sim.dt)))
    overlay = Overlay(cfg.spec.d2, cfg.spec.safety_distance, cfg.sim.dt, every,
                      min_span=1.2 * math.sqrt(float(np.max(cfg.spec.d2))))
    return Video(world, path, overlay, every, 1.0 / (every * cfg.sim.dt))


def open_video(world, cfg, path: str, warn) -> Video | None:
    """
    Open the run's video at ``path`` (MuJoCo world only), or return None.

    A kinematic world, or no offscreen GL here, gives one ``warn(text)`` and no video: the
    run goes on.
    """
    if not path:
        return None
    if not cfg.world.physics:
        warn('video_file: only the MuJoCo world renders a video (world: kinematic); the run '
             'goes on without one')
        return None
    try:
        return make_video(world, cfg, path)
    except VideoError as err:
        warn(str(err))
        return None
