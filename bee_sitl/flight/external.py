"""Our airframe as the physics of a real firmware: what ArduPilot's JSON backend and PX4's
simulator interface have in common.

In both, the firmware flies (its EKF, modes, mixer) and hands its motor outputs to
``vehicle.Quadrotor``'s four ESCs, our flight controller bypassed; the firmware's messages
drive the clock. What is ours either way lives here once: the scene at a physics rate the
protocol needs, the spawn, stepping whole physics steps while publishing the camera's frame
and the state at every control-period boundary, and contact by the scene's rule (the firmware
flies on: logged and on the state channel). The protocols (``ardupilot``, ``px4``) say only
what differs: the socket, the messages, and what their state adds. The frame side of the
sensing options (``--observation-age``, ``--drop``, ``--flow-noise``) is applied here as in
``bee_sitl.flight.sim``; ``--latency`` is refused: fly's setpoints go to the firmware itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import tunnels
from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.contact import Contact, airborne, log
from bee_sitl.flight.publisher import FramePublisher
from bee_sitl.scene import Scene


class ExternalPhysics:
    """The scene driven by a firmware's motors; subclasses speak the firmware's protocol."""

    source = "external"  # the state channel's "source", and the log lines' name
    flier = "the firmware"  # who flies on after a contact

    def __init__(self, opt: SimConfig, rate_hz: int, publish: bool = True) -> None:
        opt.refuse_latency(f"--physics-for {self.source}")
        tunnel = tunnels.load(opt.tunnel)
        self.scene = Scene(tunnel, opt.camera, airframe=opt.airframe,
                           vehicle_params={"SIM_RATE_HZ": rate_hz},
                           wind=opt.wind_model(), seed=opt.seed)
        self.quad = self.scene.quad
        self.rate = round(self.quad.rate_hz)
        self.decim = round(self.quad.control_period * self.rate)  # physics steps per frame out
        self.spawn, self.sense = opt.draw(tunnel, self.rate, self.decim)
        # with sensing: the step of a period the camera renders at (0: at its end, as without)
        self.render_at = self.decim - self.sense.render_offset if self.sense else self.decim
        self.rendered: np.ndarray | None = None  # that render, waiting for the period's end
        self.fresh = True  # the next frame starts a flight (SensingEpisode.start)
        self.out = (FramePublisher(opt.vehicle, opt.listen, opt.zenoh_config,
                                   source=opt.camera.source, connect=opt.connect,
                                   mode=opt.zenoh_mode) if publish else None)
        self.contact = Contact(self.scene, log(self.source, self.flier))
        self.steps = 0  # physics steps since the reset

    @property
    def crashed(self) -> str | None:
        """What the vehicle touched first since the reset, or None."""
        return self.contact.crashed

    @property
    def min_clearance(self) -> float:
        """Closest approach off the ground since the reset, m."""
        return self.contact.min_clearance

    def place(self, air: bool = False) -> None:
        """The vehicle back at the spawn (on the floor, or hovering at it), t = 0, no contact."""
        p = self.spawn
        self.quad.reset(position=(p[0], p[1], p[2] if air else 0.0),
                        velocity=(0.0, 0.0, 0.0), yaw=0.0, on_ground=not air)
        self.steps = 0
        self.contact.reset()
        self.rendered, self.fresh = None, True

    def state(self) -> dict[str, Any]:
        """What this protocol adds to the state channel."""
        return {}

    def publish(self) -> None:
        """One control period's frame: contact by the scene's rule, camera, Zenoh."""
        s = self.quad.state
        self.contact.check(s.position, s.t, counted=airborne(s))
        obs = self.scene.render().obs if self.rendered is None else self.rendered
        if self.sense is not None:
            obs = self.sense.start(obs) if self.fresh else self.sense.see(obs)
        self.rendered, self.fresh = None, False
        if self.out is not None:
            self.out.publish(s.t, s.position, s.velocity, s.euler, obs,
                             {"tunnel": self.scene.tunnel.name, "source": self.source,
                              "motor_commands": s.motor_commands.tolist(),
                              **self.contact.state(), **self.state()})

    def advance(self, steps: int) -> None:
        """``steps`` physics steps, publishing at every control-period boundary crossed (and
        rendering ``render_offset`` steps before it, with sensing)."""
        while steps > 0:
            into = self.steps % self.decim
            m = min(steps, self.decim - into)
            if into < self.render_at:
                m = min(m, self.render_at - into)
            self.quad.advance(m / self.rate)
            self.steps += m
            steps -= m
            if self.render_at < self.decim and self.steps % self.decim == self.render_at:
                self.rendered = self.scene.render().obs
            if self.steps % self.decim == 0:
                self.publish()

    def close(self) -> None:
        if self.out is not None:
            self.out.close()
            self.out = None
