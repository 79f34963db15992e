"""``swarm view``: a live web page of a run (over its Zenoh prefix) or of a finished results folder.

:mod:`.frames` is the pure core (what is known of a run, and the decimated frame the page draws), :mod:`.live`
and :mod:`.folder` fill it from a running fabric and from a results folder, :mod:`.page` is the Bokeh document and
:mod:`.server` the Bokeh server on loopback.  docs/view.md.
"""
