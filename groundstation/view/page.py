"""The view's Bokeh document: one page per browser, drawn from :func:`~groundstation.view.frames.build_frame`.

The page (docs/view.md): a status line (run, policy, slot, transmission rate, state, lost followers, stale
inputs, missed deadlines), the formation in the horizontal plane (east right, north up: positions, targets,
trails), the delta raster of the last slots (follower x slot: sent, sent and lost, silent), the error cost and
the radiated power against its budget over the run, and per follower the CSI error and the losses over the
raster's window.  A live page redraws every :data:`PERIOD_MS` milliseconds whatever the run's pace; a
results folder's page has a slider (and a play button) over its slots.

Every model the tests read has a ``name``: ``status``, ``formation``, ``targets``, ``trails``, ``raster``,
``cost``, ``power``, ``followers``, ``slider``.
"""
from __future__ import annotations

import html
import time

import numpy as np

#: How often a live page redraws (ms): at most four frames a second, whatever the slot rate.
PERIOD_MS = 250
#: The run-long series and the per-follower bars are redrawn every SLOW_EVERY-th frame only.
SLOW_EVERY = 4
#: A frame is sent no sooner than PACE times what the browser took to paint the last one after it was sent.
PACE = 3.0
#: A frame the browser never says it painted (a closed tab, a lost message) holds the next one this long at most.
ACK_TIMEOUT_S = 5.0


def _colors(m: int) -> list[str]:
    from bokeh.palettes import Category10, Turbo256

    if m <= 10:
        return list(Category10[10][:m])
    return [Turbo256[int(i)] for i in np.linspace(20, 235, m)]


def _finite(a) -> np.ndarray:
    """A float array (NaN where nothing is to be drawn; Bokeh sends float arrays in binary, NaN included)."""
    return np.asarray(a, dtype=float)


def status_html(frame: dict, extra: dict) -> str:
    st = frame["status"]
    slot = frame["slot"] + 1  # slots done
    parts = [f"<b>{html.escape(st.name or 'run')}</b>", html.escape(st.policy or ""),
             f"slot <span class='slot'>{slot}</span> / {frame['slots']}",
             f"{frame['followers']} followers",
             f"transmit rate {frame['rate']:.3f}" if np.isfinite(frame["rate"]) else "transmit rate -",
             f"<i>{html.escape(st.state)}</i>"]
    if "rate" in extra:
        parts.append(f"{extra['rate']:.1f} slots/s")
    if extra.get("lag_s") is not None:  # (with the frame's time, hidden: what the page shows is that much older)
        parts.append(f"view lag <span class='lag'>{1e3 * extra['lag_s']:.0f}</span> ms"
                     f"<span class='at' style='display:none'>{extra['at']:.3f}</span>")
    if frame["first"]:
        parts.append(f"joined at slot {frame['first']}")
    lost = st.lost_followers
    parts.append("lost: " + (", ".join(f"{k} (slot {v})" for k, v in sorted(lost.items())) if lost else "none"))
    stale = extra.get("stale")
    if stale is not None:
        parts.append("stale inputs: " + (", ".join(f"follower {k}" for k in stale) if stale else "none"))
    parts.append(f"missed deadlines {st.missed}")
    if st.malformed:
        parts.append(f"malformed samples {st.malformed}")
    if st.modes:  # grouped: "6 OFFBOARD, armed" or "5 OFFBOARD, armed; 1 HOLD, disarmed (4)"
        groups: dict[str, list[int]] = {}
        for k, v in sorted(st.modes.items()):
            groups.setdefault(v, []).append(k)
        big = max(groups, key=lambda g: len(groups[g]))
        parts.append("<span class='vehicles'>vehicles: " + "; ".join(
            f"{len(ks)} {html.escape(g)}" + ("" if g == big else f" ({', '.join(map(str, ks[:8]))}"
                                             f"{', ...' if len(ks) > 8 else ''})") for g, ks in groups.items())
            + "</span>")
    return " &middot; ".join(parts)


class Page:
    """The figures and their data sources; :meth:`draw` puts a frame on them."""

    def __init__(self, followers: int, slots: int, window: int, formation_note: str = "", live: bool = True):
        from bokeh.layouts import column, row
        from bokeh.models import ColumnDataSource, Div, LinearColorMapper, Range1d, Span
        from bokeh.plotting import figure

        m = self.m = followers
        self.window = window
        colors = _colors(m)
        # fixed sizes throughout: a Div whose text changes in a stretched layout makes BokehJS lay out the whole
        # page again, four times a second (seen: a loaded browser fell seconds behind)
        self.status = Div(name="status", text="waiting for the run", width=1190, height=44,
                          styles={"font-family": "sans-serif", "font-size": "14px"})

        f = figure(title="Formation (horizontal plane)" + formation_note, width=430, height=430,
                   x_axis_label="east", y_axis_label="north", match_aspect=True, tools="pan,wheel_zoom,reset,save")
        self.trails = ColumnDataSource(name="trails", data={"xs": [[]] * m, "ys": [[]] * m, "color": colors})
        f.multi_line("xs", "ys", source=self.trails, line_color="color", line_alpha=0.45, line_width=1.5)
        self.targets = ColumnDataSource(name="targets", data={"x": np.zeros(m), "y": np.zeros(m), "color": colors})
        f.scatter("x", "y", source=self.targets, marker="x", size=12, line_color="color", line_width=2,
                  legend_label="target")
        self.formation = ColumnDataSource(name="formation", data={
            "x": np.zeros(m), "y": np.zeros(m), "color": colors, "follower": [str(k) for k in range(1, m + 1)]})
        f.scatter("x", "y", source=self.formation, size=10, fill_color="color", line_color="black",
                  legend_label="follower")
        if m <= 12:
            f.text("x", "y", text="follower", source=self.formation, x_offset=6, y_offset=-6, text_font_size="9pt")
        f.legend.location = "top_left"
        f.legend.background_fill_alpha = 0.5

        r = figure(title=f"Transmissions (delta), last {window} slots: black sent, orange lost, white silent",
                   width=760, height=430, x_axis_label="slot", y_axis_label="follower",
                   x_range=Range1d(0, window), y_range=Range1d(0.5, m + 0.5), tools="save")
        self.raster = ColumnDataSource(name="raster", data={"image": [np.full((m, window), np.nan)], "x": [0],
                                                            "dw": [window]})
        mapper = LinearColorMapper(palette=["#ffffff", "#f28e2b", "#1a1a1a"], low=0, high=1, nan_color="#ececec")
        r.image("image", x="x", y=0.5, dw="dw", dh=m, source=self.raster, color_mapper=mapper)
        if m <= 25:
            from bokeh.models import FixedTicker

            r.yaxis.ticker = FixedTicker(ticks=list(range(1, m + 1)))
        self.raster_fig = r

        c = figure(title="Tracking error cost sum ||x - r||^2", width=595, height=300,
                   x_axis_label="slot", y_axis_type="log", tools="pan,wheel_zoom,box_zoom,reset,save")
        self.cost = ColumnDataSource(name="cost", data={"x": [], "y": []})
        c.line("x", "y", source=self.cost, line_width=1.5)

        p = figure(title="Radiated power (W): per slot, running mean, budget", width=595, height=300,
                   x_axis_label="slot", tools="pan,wheel_zoom,box_zoom,reset,save")
        self.power = ColumnDataSource(name="power", data={"x": [], "y": [], "peak": [], "mean": []})
        p.line("x", "peak", source=self.power, line_color="#bbbbbb", legend_label="peak of bucket")
        p.line("x", "y", source=self.power, line_color="#1f77b4", legend_label="mean of bucket")
        p.line("x", "mean", source=self.power, line_color="#d62728", line_width=2, legend_label="running mean")
        self.avg_span = Span(location=0, dimension="width", line_color="#2ca02c", line_dash="dashed", line_width=2,
                             visible=False)
        self.peak_span = Span(location=0, dimension="width", line_color="#9467bd", line_dash="dotted", line_width=2,
                              visible=False)
        p.add_layout(self.avg_span)
        p.add_layout(self.peak_span)
        p.legend.location = "top_left"
        p.legend.background_fill_alpha = 0.5

        names = [str(k) for k in range(1, m + 1)]
        title = (f"Channel per follower (last {window} slots): CSI error ||Hhat - H||^2 (dB)" if live else
                 f"Mean radiated power per follower (W), last {window} slots (a folder holds no CSI error)")
        q = figure(title=title, width=595, height=260, x_range=names, tools="save")
        self.followers = ColumnDataSource(name="followers", data={
            "follower": names, "csi_db": np.zeros(m), "power": np.zeros(m), "tx": np.zeros(m), "lost": np.zeros(m),
            "color": colors})
        q.vbar(x="follower", top="csi_db" if live else "power", source=self.followers, width=0.8,
               fill_color="color", line_color=None)
        q2 = figure(title=f"Transmissions and losses per follower (last {window} slots)", width=595, height=260,
                    x_range=q.x_range, tools="save")
        q2.vbar(x="follower", top="tx", source=self.followers, width=0.8, fill_color="#9ecae1", line_color=None,
                legend_label="sent")
        q2.vbar(x="follower", top="lost", source=self.followers, width=0.5, fill_color="#f28e2b", line_color=None,
                legend_label="lost")
        q2.legend.background_fill_alpha = 0.5
        self.controls = column(width=1190)  # (a results folder's slider and play button)
        self.layout = column(self.status, *([] if live else [self.controls]), row(f, r), row(c, p), row(q, q2))

    def draw(self, frame: dict, extra: dict | None = None, full: bool = True, status: str | None = None) -> None:
        """Put ``frame`` (:func:`~groundstation.view.frames.build_frame`) on the page; without ``full``, only the
        status, the formation and the raster (the run-long series and the bars change slowly)."""
        fm = frame["formation"]
        self.formation.data.update(x=_finite(fm["e"]), y=_finite(fm["n"]))
        self.targets.data.update(x=_finite(fm["te"]), y=_finite(fm["tn"]))
        self.trails.data.update(xs=[_finite(e) for e in frame["trails"]["e"]],
                                ys=[_finite(n) for n in frame["trails"]["n"]])
        x0 = frame["raster_x0"]
        self.raster.data.update(image=[np.asarray(frame["raster"], dtype=float)], x=[x0])
        self.raster_fig.x_range.update(start=x0, end=x0 + self.window)
        self.status.text = status if status is not None else status_html(frame, extra or {})
        if not full:
            return
        cx, cy = frame["cost"]
        cy = np.where(np.asarray(cy) > 0, cy, np.nan)  # (log axis)
        self.cost.data = {"x": _finite(cx), "y": _finite(cy)}
        px, py, ppk = frame["power"]
        _, pm = frame["power_running"]
        self.power.data = {"x": _finite(px), "y": _finite(py), "peak": _finite(ppk), "mean": _finite(pm)}
        b = frame["budget"]
        for span, value in ((self.avg_span, b["average_w"]), (self.peak_span, b["peak_w"])):
            span.visible = value is not None
            if value is not None:
                span.location = value
        fp = frame["followers_panel"]
        self.followers.data.update(csi_db=_finite(np.nan_to_num(fp["csi_db"], nan=0.0)),
                                   power=_finite(np.nan_to_num(fp["power"], nan=0.0)), tx=_finite(fp["tx"]),
                                   lost=_finite(fp["lost"]))


def live_document(doc, source, data) -> None:
    """A page that follows a :class:`~groundstation.view.live.LiveSource` (its ``data``)."""
    from .frames import WINDOW, build_frame

    from bokeh.models import CustomJS, Div

    page = Page(data.m, data.slots, WINDOW)
    doc.title = f"swarm view: {data.status.name or 'run'}"
    # Pacing: the browser says when it has painted a frame (``ack``, set after the next paint), and the next
    # frame goes only then, and no sooner than PACE times the time the browser took: a slow or loaded browser
    # gets fewer frames instead of a queue of them (it never falls behind), and spends at most about 1/PACE of
    # a core drawing.
    ack = Div(name="ack", text="0", visible=False)
    page.status.js_on_change("tags", CustomJS(args={"ack": ack}, code=(
        "const n = String(cb_obj.tags[0]);"
        " requestAnimationFrame(() => setTimeout(() => { ack.text = n; }, 0));")))
    doc.add_root(page.layout)
    doc.add_root(ack)
    st = {"sent": 0, "sent_at": 0.0, "acked": 0, "render_s": 0.0, "slot": None, "status": None}

    def on_ack(_attr, _old, new):
        try:
            n = int(new)
        except ValueError:
            return
        if n == st["sent"]:
            st["acked"] = n
            st["render_s"] = time.monotonic() - st["sent_at"]

    ack.on_change("text", on_ack)

    def update():
        now = time.monotonic()
        waiting = st["acked"] < st["sent"]
        if waiting and now - st["sent_at"] < ACK_TIMEOUT_S:
            return  # the browser has not painted the last frame yet
        if now - st["sent_at"] < PACE * st["render_s"]:
            return
        with source.lock:
            frame = build_frame(data)
            extra = {"rate": source.rate(), "stale": source.stale(), "lag_s": source.lag_s(), "at": time.time()}
        key = (frame["slot"], status_html(frame, extra))
        if key == (st["slot"], st["status"]):
            return
        st["slot"], st["status"] = key
        st["sent"] += 1
        st["sent_at"] = now
        doc.hold("combine")  # the frame's changes go to the browser as one message, drawn once
        try:
            page.draw(frame, extra, full=st["sent"] % SLOW_EVERY == 1, status=key[1])
            page.status.tags = [st["sent"]]
        finally:
            doc.unhold()

    update()
    st["acked"] = st["sent"]  # (the first frame is in the document the browser loads: no change event to ack)
    doc.add_periodic_callback(update, PERIOD_MS)


def folder_document(doc, load) -> None:
    """A page over a results folder (``load()`` reads it: :func:`~groundstation.view.folder.load_folder`), with
    a slider and a play button over its slots."""
    from bokeh.models import Button, Slider

    from .frames import WINDOW, build_frame

    data = load()
    note = "" if getattr(data, "has_positions", True) else " - no positions.csv in this folder"
    page = Page(data.m, data.slots, WINDOW, formation_note=note, live=False)
    doc.title = f"swarm view: {data.status.name or 'results'}"
    last = max(data.latest, 0)
    slider = Slider(name="slider", start=0, end=max(last, 1), value=last, step=1, title="slot",
                    width=1190, disabled=data.latest < 1)
    play = Button(label="play", width=80, name="play")
    page.controls.children = [slider, play]
    doc.add_root(page.layout)
    state = {"callback": None}

    def show(t: int) -> None:
        doc.hold("combine")
        try:
            page.draw(build_frame(data, int(t)))
        finally:
            doc.unhold()

    slider.on_change("value", lambda _a, _o, new: show(new))  # (a frame costs milliseconds: every value is drawn)

    def step():
        step_by = max(1, (last + 1) // 200)
        if slider.value >= last:
            toggle()
            return
        slider.value = min(last, slider.value + step_by)

    def toggle():
        if state["callback"] is None:
            if slider.value >= last:
                slider.value = 0
            state["callback"] = doc.add_periodic_callback(step, PERIOD_MS)
            play.label = "pause"
        else:
            doc.remove_periodic_callback(state["callback"])
            state["callback"] = None
            play.label = "play"

    play.on_click(toggle)
    show(last)
