"""The viewer in the browser: viser's scene and panel, filled by numpynerf.view.scene.

The one module that imports viser.  Every array it sends is computed by view.scene from the
library (frustums from the cameras, samples from the pipeline, renders from views); this
module only places them and listens.  viser calls the panel's callbacks on its own threads:
they only record what was asked; the field is read on the caller's thread, in `update` --
between training steps with `train --view` (the field never changes during a render), in a
loop with `view`.

    scene tree:  /cameras/i      training camera i as a frustum with its image (click: select)
                 /rays, /samples the selected camera's rays and their samples
                 /occupancy      the centres of the occupied cells of the occupancy grid
                 /surface        the export command's surface points (on request)
    background:  the live render from each browser's own camera (Progressive, RenderBudget)
"""
from __future__ import annotations

import threading
import time

import numpy as np
import viser

from numpynerf.view import scene as drawn

THUMBNAIL = 64          # px of the longer side of a frustum's image


class Viewer:
    """A viser server showing a run: `run` has field, cfg, occupancy, view_settings(), the
    Scene (numpynerf.data.scene: H, W, images_train, c2ws_train, dist) as `scene`, K, and
    `curve` (PSNR records).

    share: the most of the wall time that live renders may take (RenderBudget); refresh_s:
    re-render a still camera every refresh_s seconds (a field that trains), None: never.
    """

    def __init__(self, run, port: int = 8080, host: str = "127.0.0.1", share: float = 1.0,
                 refresh_s=None, levels=(64, 128, 256), log=print):
        self.run, self.log, self.levels, self.refresh_s = run, log, levels, refresh_s
        self.budget = drawn.RenderBudget(share)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.live, self.first_render, self.first_render_s = {}, set(), None
        self.lock = threading.Lock()
        self.asked = {"camera": 0, "rays": True, "grid": True, "surface": False, "restart": False}
        self.add_cameras()
        self.add_panel()
        self.server.on_client_connect(self.on_connect)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.log(f"viewer at {self.url} (Ctrl-C stops it)")

    # ------------------------------------------------------------ building
    def add_cameras(self) -> None:
        """Every training camera as a frustum with a thumbnail of its image; a click on one
        selects it."""
        scene = self.run.scene
        c2ws, images = np.asarray(scene.c2ws_train), scene.images_train
        scale, step = drawn.frustum_scale(c2ws), max(1, max(scene.H, scene.W) // THUMBNAIL)
        for i in range(len(c2ws)):
            pose = self.pose(i)
            thumb = (np.clip(images[i][::step, ::step, :3], 0, 1) * 255).astype(np.uint8)
            frustum = self.server.scene.add_camera_frustum(
                f"/cameras/{i}", pose["fov"], pose["aspect"], scale=scale, image=thumb,
                format="jpeg", wxyz=pose["wxyz"], position=pose["position"],
                color=(40, 90, 200), thickness=scale * 0.03)
            frustum.on_click(lambda event, i=i: self.select(i))

    def add_panel(self) -> None:
        """The controls: what the live render shows, its background, the chosen camera and
        how its samples are coloured, the grid and surface layers, render time, PSNR curve."""
        gui, cfg, n = self.server.gui, self.run.cfg, len(self.run.scene.c2ws_train)
        self.mode = gui.add_dropdown("live render", drawn.MODES, initial_value="rgb")
        self.background = gui.add_rgb("background", tuple(int(255 * c) for c in cfg.background))
        self.camera = gui.add_slider("camera", 0, max(n - 1, 1), 1, 0)
        self.color_by = gui.add_dropdown("samples by", ("occupancy", "weight"))
        self.go_to = gui.add_button("view from this camera")
        self.show_grid = gui.add_checkbox("occupancy grid", False)
        self.make_surface = gui.add_button("surface points (export)")
        self.timing = gui.add_markdown("render: waiting for a browser")
        self.curve = None
        if self.run.curve is not None:       # x: iterations (uPlot's default x is a time in s)
            self.curve = gui.add_uplot(*self.curve_data(), title="validation PSNR (dB)",
                                       aspect=1.6, scales={"x": {"time": False}},
                                       axes=({"label": "iteration"}, {}))
        for control in (self.mode, self.background):
            control.on_update(lambda _: self.ask(restart=True))
        self.camera.on_update(lambda _: self.ask(camera=min(int(self.camera.value), n - 1), rays=True))
        self.color_by.on_update(lambda _: self.ask(rays=True))
        self.show_grid.on_update(lambda _: self.ask(grid=True))
        self.make_surface.on_click(lambda _: self.ask(surface=True))
        self.go_to.on_click(lambda event: self.view_from(event.client, self.asked["camera"]))

    def curve_data(self):
        """uPlot's (x, y) arrays of the run's curve, and its two series."""
        curve = self.run.curve or [{"iter": 0, "val_psnr": np.nan}]
        x = np.array([r["iter"] for r in curve], np.float64)
        y = np.array([r["val_psnr"] for r in curve], np.float64)
        return (x, y), ({"label": "iteration"}, {"label": "PSNR", "stroke": "#e0462a"})

    def on_connect(self, client) -> None:
        """A new browser starts behind training camera 0 (1.6 times as far from the origin,
        looking at it), so that camera's frustum and rays are in view."""
        pose = self.pose(0)
        with client.atomic():
            client.camera.position = 1.6 * pose["position"]
            client.camera.look_at = (0.0, 0.0, 0.0)
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.fov = pose["fov"]

    def pose(self, i: int) -> dict:
        """Training camera i as view.scene.camera_pose places it."""
        scene = self.run.scene
        return drawn.camera_pose(self.run.K, scene.c2ws_train[i], scene.H, scene.W)

    def view_from(self, client, i: int) -> None:
        """Put the browser's camera where training camera i stands (its pose and fov)."""
        pose = self.pose(i)
        with client.atomic():
            client.camera.position = pose["position"]
            client.camera.wxyz = pose["wxyz"]
            client.camera.fov = pose["fov"]

    def select(self, i: int) -> None:
        """A click on frustum i: it becomes the chosen camera (the slider follows)."""
        self.camera.value = i
        self.ask(camera=i, rays=True)

    def ask(self, **what) -> None:
        """Record a request of the panel (viser's thread); update() carries it out."""
        with self.lock:
            self.asked.update(what)

    # ------------------------------------------------------------ the caller's thread
    def update(self) -> None:
        """Carry out what was asked, then the live renders that are due and within budget."""
        with self.lock:
            asked = dict(self.asked)
            self.asked.update(rays=False, grid=False, surface=False, restart=False)
        if asked["rays"]:
            self.draw_samples(asked["camera"])
        if asked["grid"]:
            self.draw_grid()
        if asked["surface"]:
            self.draw_surface()
        for client in list(self.server.get_clients().values()):
            self.render_for(client, asked["restart"])

    def refresh_layers(self) -> None:
        """Redraw the samples and the grid from the current field (training moved them)."""
        self.ask(rays=True, grid=True)

    def draw_samples(self, i: int) -> None:
        scene, run = self.run.scene, self.run
        s = drawn.camera_samples(run.field, run.view_settings(), run.K, scene.c2ws_train[i],
                                 scene.H, scene.W, dist=scene.dist)
        segments = np.stack([s.origins, s.ends], axis=1)                   # (n, 2, 3)
        self.server.scene.add_line_segments("/rays", segments, (90, 140, 230),
                                            thickness=0.002)
        self.server.scene.add_point_cloud("/samples", s.pts.reshape(-1, 3),
                                          drawn.sample_colors(s, self.color_by.value),
                                          point_size=0.012, point_shape="circle")

    def draw_grid(self) -> None:
        occupancy = self.run.occupancy
        # a grid never refreshed has every cell occupied: nothing to see, much to draw
        if occupancy is None or not occupancy.updates or not self.show_grid.value:
            self.server.scene.remove_by_name("/occupancy")
            return
        centres = drawn.occupied_centres(occupancy)
        self.server.scene.add_point_cloud("/occupancy", centres, (60, 170, 90),
                                          point_size=occupancy.cell_size * 0.6)

    def draw_surface(self) -> None:
        run = self.run
        xyz, rgb = drawn.surface(run.field, run.occupancy, run.cfg.box)
        self.server.scene.add_point_cloud("/surface", xyz, (rgb * 255).astype(np.uint8),
                                          point_size=2 * run.cfg.box / 64)

    def render_for(self, client, restart: bool) -> None:
        """The next progressive render of this browser's camera, if one is due and the budget
        allows it, as the scene's background image."""
        state = self.live.setdefault(client.client_id, drawn.Progressive(
            self.levels, refresh_s=self.refresh_s))
        if restart:
            state.restart()
        try:
            cam = client.camera
            key = (tuple(cam.wxyz), tuple(cam.position), cam.fov, cam.aspect)
        except AssertionError:                          # the browser sent no camera yet
            return
        height = state.next_height(key, time.perf_counter())
        if height is None:
            return
        c2w, H, W, focal = drawn.viewer_camera(cam.wxyz, cam.position, cam.fov, cam.aspect,
                                               height)
        if not self.budget.allows(H * W):
            return
        t0 = time.perf_counter()
        image = drawn.render_image(self.run.field, self.run.view_settings(), c2w, H, W, focal,
                                   self.mode.value, np.asarray(self.background.value) / 255.0)
        seconds = time.perf_counter() - t0
        self.budget.charge(seconds, H * W)
        client.scene.set_background_image((image * 255).astype(np.uint8), format="jpeg")
        state.rendered(time.perf_counter())
        self.timing.content = f"render: {W} x {H} px in {seconds:.2f} s ({self.mode.value})"
        if client.client_id not in self.first_render:
            self.first_render.add(client.client_id)
            self.first_render_s = self.first_render_s or seconds
            self.log(f"browser {client.client_id}: first live render, {W} x {H} px in "
                     f"{seconds:.2f} s")

    def add_record(self) -> None:
        """The PSNR curve again, after the run recorded an evaluation."""
        if self.curve is not None:
            self.curve.data = self.curve_data()[0]

    def serve(self, stop: threading.Event, period: float = 0.03) -> None:
        """update() every `period` seconds until stop is set."""
        while not stop.is_set():
            self.update()
            stop.wait(period)

    def close(self) -> None:
        self.server.stop()
