"""
A top-down video of a MuJoCo run, rendered offscreen with MuJoCo's own renderer (no ROS).

``video_file`` ending in ``.mp4`` is encoded with imageio's ffmpeg (``imageio-ffmpeg``
ships the binary); any other name is a folder that gets one PNG per frame
(``frame_00000.png`` ...).  Frames are taken every ``every`` steps (25 frames per simulated
second by default), the camera above the middle of the robots' bounding box.  Where no
offscreen GL is available (no EGL, no OSMesa) :class:`VideoError` says so in one line; the
simulator then runs without a video.  With Mesa's software EGL (llvmpipe) a frame costs
about 0.2 s on two busy cores: leave videos off for measurements.
"""

from __future__ import annotations

import os

__all__ = ['open_video', 'Video', 'VideoError']


class VideoError(RuntimeError):
    """The video cannot be made here (one line: no offscreen GL, or no encoder)."""


class Video:
    """
    Frames of ``world`` (a :class:`.mujoco_world.MujocoWorld`) into ``path``.

    :param span: the camera's distance above the floor [m] (about the view's width).
    :param fps: frames per second of the file (simulated time: one frame every ``every``
        steps of ``dt``).
    """

    def __init__(self, world, path: str, span: float, every: int, fps: float) -> None:
        self.path, self.span, self.every = path, span, max(1, int(every))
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
        robots = self._world.robots                 # the camera above the robots' bounding box
        centre = (robots.min(axis=0) + robots.max(axis=0)) / 2
        image = self._world.frame(self._renderer, self.span, centre)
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


def open_video(world, cfg, path: str, warn) -> Video | None:
    """
    Open the run's video at ``path`` (MuJoCo world only), or return None.

    25 frames per simulated second, the camera 2 formation scales above the floor (a view
    about 2.2 scales wide and 1.7 high: the formation and some room around it).  A kinematic
    world, or no offscreen GL here, gives one ``warn(text)`` and no video: the run goes on.
    """
    if not path:
        return None
    if not cfg.world.physics:
        warn('video_file: only the MuJoCo world renders a video (world: kinematic); the run '
             'goes on without one')
        return None
    every = max(1, round(1.0 / (25.0 * cfg.sim.dt)))
    try:
        return Video(world, path, 2.0 * cfg.spec.scale, every, 1.0 / (every * cfg.sim.dt))
    except VideoError as err:
        warn(str(err))
        return None
