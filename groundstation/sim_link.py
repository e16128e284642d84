"""The ground station's zenoh side: simulator control and the truth/internals tap.

One peer session (multicast scouting off, no listening socket) that connects
to the simulator's and the flight stack's loopback endpoints of the instance
(:func:`protocols.zenoh_link.default_endpoints`), or to the endpoints given,
or uses a zenoh config file (several hosts). Zenoh peers do not forward for
each other, so the ground station links to both processes itself.
"""

from __future__ import annotations

import math
import time

import numpy as np

from protocols import messages as msgs
from protocols import zenoh_link as zl


class SimLinkError(RuntimeError):
    """No simulator answered, or it refused the request."""


class SimLink:
    def __init__(self, sysid: int, instance: int, connect: list[str] | None = None,
                 config_file: str | None = None):
        import zenoh

        self.sysid = sysid
        if connect is None and config_file is None:
            connect = zl.default_endpoints("groundstation", instance)[1]
        self.connect = list(connect or [])
        try:
            cfg = zl.make_config(listen=[], connect=self.connect, config_file=config_file)
            self.session = zenoh.open(cfg)
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError
            raise SimLinkError(f"zenoh: {exc}") from None
        self._subs: list = []
        self.truth_rx = zl.RxStats()
        self.status_rx = zl.RxStats()

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []
        self.session.close()

    def __enter__(self) -> SimLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def tap(self, on_truth, on_status) -> None:
        """Subscribe to truth and control status; decoded messages go to the callbacks
        (zenoh threads); sequence gaps are counted in ``truth_rx`` / ``status_rx``."""
        self._subs += [
            zl.declare_typed_subscriber(self.session, zl.key(self.sysid, zl.TRUTH),
                                        msgs.TruthMsg, on_truth, self.truth_rx),
            zl.declare_typed_subscriber(self.session, zl.key(self.sysid, zl.CONTROL_STATUS),
                                        msgs.ControlStatusMsg, on_status, self.status_rx),
        ]

    def gaps(self) -> dict:
        return {"truth": self.truth_rx.seq.as_dict(), "status": self.status_rx.seq.as_dict()}

    def _request(self, part: str, req, reply_cls, timeout_s: float):
        """Query, retrying while nothing answers (a new session sees queryables after a
        moment); a reply, even an error one, ends the retries."""
        end = time.monotonic() + timeout_s
        key = zl.key(self.sysid, part)
        while True:
            left = end - time.monotonic()
            try:
                return zl.request(self.session, key, req, reply_cls,
                                  timeout_s=max(0.2, min(1.0, left)))
            except zl.RequestError as exc:
                if "no reply" not in str(exc):
                    raise SimLinkError(str(exc)) from None
                if time.monotonic() >= end:
                    raise SimLinkError(
                        f"no simulator answered on {key} within {timeout_s:g} s "
                        f"(zenoh endpoints: {', '.join(self.connect) or 'from config'})"
                    ) from None
                time.sleep(0.1)

    def drop_payload(self, mass_kg: float, height_m: float, point_B=(0.2, 0.2),
                     impact_time_s: float = math.nan,
                     timeout_s: float = 5.0) -> msgs.PayloadReply:
        req = msgs.PayloadRequest(mass_kg, height_m, np.asarray(point_B, dtype=float),
                                  impact_time_s)
        rep = self._request(zl.SIM_PAYLOAD, req, msgs.PayloadReply, timeout_s)
        if not rep.ok:
            raise SimLinkError(f"the simulator refused the drop: {rep.error}")
        return rep
