"""A real browser for the view's tests: Debian's headless Chromium driven by Selenium through Debian's
chromedriver (the two come from one package build, so they always match; Selenium downloads nothing).

:func:`chromium` installs the packages with apt where they are missing (CI's fresh machine: root, Debian) and
says why not where it cannot; the tests skip with that reason.  The flags are those this machine's network
needs (no background connections, no sandbox as root).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
_why_not: list[str] = []


def install() -> str | None:
    """Make sure Chromium and chromedriver are there; None when they are, else the reason they are not."""
    if os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER):
        return None
    if _why_not:
        return _why_not[0]
    if shutil.which("apt-get") is None:
        why = "no apt-get to install Debian's chromium and chromium-driver"
    elif os.geteuid() != 0:
        why = "chromium and chromium-driver are missing and installing them needs root"
    else:
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        run = subprocess.run(["apt-get", "install", "-y", "-q", "chromium", "chromium-driver"], env=env,
                             capture_output=True, text=True, timeout=900)
        if run.returncode != 0:  # the package lists may be stale on a fresh machine
            subprocess.run(["apt-get", "update", "-q"], env=env, capture_output=True, timeout=600)
            run = subprocess.run(["apt-get", "install", "-y", "-q", "chromium", "chromium-driver"], env=env,
                                 capture_output=True, text=True, timeout=900)
        why = None if run.returncode == 0 else "apt-get install chromium chromium-driver failed: " + (
            run.stderr.strip().splitlines() or ["?"])[-1]
    if why is not None:
        _why_not.append(why)
    return why


def driver(width: int = 1400, height: int = 1300, nice: int | None = None):
    """A headless Chromium under Selenium (the caller quits it); with ``nice``, Chromium runs at that lower CPU
    priority (a browser beside a real-time run on a small machine)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    if nice:
        wrapper = os.path.join(tempfile.mkdtemp(prefix="swarm-view-nice-"), "chromium")
        with open(wrapper, "w") as fh:
            fh.write(f'#!/bin/sh\nexec nice -n {int(nice)} {CHROMIUM} "$@"\n')
        os.chmod(wrapper, 0o755)
        opts.binary_location = wrapper
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--window-size={width},{height}",
                 f"--user-data-dir={tempfile.mkdtemp(prefix='swarm-view-chromium-')}"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


#: JavaScript: the page's Bokeh model named arguments[0], as the browser holds it (what the server sent).
MODEL = "const d = window.Bokeh && Bokeh.documents[0]; return d ? d.get_model_by_name(arguments[0]) : null;"


def model_field(drv, name: str, script: str):
    """``script`` evaluated with ``m`` the page's model ``name`` (None until the document is there)."""
    return drv.execute_script(
        "const d = window.Bokeh && Bokeh.documents[0]; if (!d) return null;"
        " const m = d.get_model_by_name(arguments[0]); if (!m) return null; " + script, name)


def page_text(drv) -> str:
    """The text the page shows, through Bokeh's shadow roots (Bokeh 3 draws each widget in one)."""
    return drv.execute_script("""
        const out = [];
        const walk = (node) => {
          if (node.shadowRoot) walk(node.shadowRoot);
          for (const c of node.childNodes) {
            if (c.nodeType === 3) out.push(c.textContent); else walk(c);
          }
        };
        walk(document.body);
        return out.join(' ');""")


def canvas_digest(drv) -> list:
    """A digest of every canvas the page draws on (through the shadow roots): changes when the plots change."""
    return drv.execute_script("""
        const out = [];
        const walk = (node) => {
          if (node.shadowRoot) walk(node.shadowRoot);
          for (const c of node.children || []) {
            if (c.tagName === 'CANVAS') {
              const u = c.toDataURL(); let h = 0;
              for (let i = 0; i < u.length; i += 7) h = (h * 31 + u.charCodeAt(i)) | 0;
              out.push(h);
            }
            walk(c);
          }
        };
        walk(document.body);
        return out;""")
