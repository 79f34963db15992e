"""The view's web server: a Bokeh server on loopback (by default) serving the page of a live run or a folder.

Everything the browser loads comes from this server: the page and BokehJS, which ships in the ``bokeh``
package (nothing is fetched from the internet).  :func:`serve` prints ``view: URL`` once the page answers and
runs until SIGINT or SIGTERM.
"""
from __future__ import annotations

import signal
import sys

#: What ``serve`` prints (flushed) when the page is up; ``swarm run --view`` and the tests wait for it.
READY = "view: "
#: The view is an onlooker: it runs at this lower CPU priority (``nice``), so that on a loaded machine the run's
#: processes come first (SWARM_VIEW_NICE=0 keeps the priority it started with).
NICE = 10


def make_server(make_document, host: str = "127.0.0.1", port: int = 0):
    """A started Bokeh server for the page ``make_document(doc)`` at ``http://host:port/`` (port 0: a free one)."""
    import socket

    from bokeh.application import Application
    from bokeh.application.handlers.function import FunctionHandler
    from bokeh.server.server import Server

    if port == 0:  # (Bokeh wants the port before it binds: its websocket origins name it)
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, 0))
            port = s.getsockname()[1]
    origins = sorted({f"{host}:{port}", f"localhost:{port}", f"127.0.0.1:{port}"})
    server = Server({"/": Application(FunctionHandler(make_document))}, address=host, port=port,
                    allow_websocket_origin=origins, num_procs=1,
                    unused_session_lifetime_milliseconds=15000, check_unused_sessions_milliseconds=5000)
    server.start()
    return server


def url_of(server, host: str) -> str:
    return f"http://{host}:{server.port}/"


def lower_priority() -> None:
    """``os.nice(NICE)`` (or SWARM_VIEW_NICE), where the system allows it."""
    import os

    try:
        os.nice(int(os.environ.get("SWARM_VIEW_NICE", NICE)))
    except (OSError, ValueError):
        pass


def serve(make_document, host: str, port: int, on_stop=None) -> int:
    """Serve until SIGINT or SIGTERM; returns the exit status (0)."""
    lower_priority()
    try:
        server = make_server(make_document, host, port)
    except OSError as exc:
        print(f"swarm view: cannot listen on {host}:{port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    loop = server.io_loop

    def stop(*_):
        loop.add_callback_from_signal(loop.stop)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    print(READY + url_of(server, host), flush=True)
    try:
        loop.start()
    finally:
        if on_stop is not None:
            on_stop()
        server.stop()
    return 0
