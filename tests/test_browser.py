"""The trajectory editor in a real browser: JupyterLab + headless Chromium, driven by Playwright.

JupyterLab serves a temporary copy of notebooks/09_trajectory_editor.ipynb (fast mode, its
"teardown" cell left out so the editor stays open) on 127.0.0.1 with a token and throwaway
config, runtime and settings folders. Chromium opens it, runs all cells, drags the height
slider and checks that the f1 label and the meshcat canvas both changed. Every wait is bounded;
the server, its kernel and the kernel's meshcat server are stopped at the end.

Skips (not fails) only when /usr/bin/chromium is absent (``.ci/run`` installs it).
"""
from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "09_trajectory_editor.ipynb"
SERVER_START_S = 90
NOTEBOOK_RUN_S = 240
CHANGE_S = 45


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _copy_notebook(target: Path) -> None:
    """The notebook without its teardown cell (which would close the editor)."""
    nb = json.loads(NOTEBOOK.read_text(encoding="utf-8"))
    nb["cells"] = [c for c in nb["cells"] if "teardown" not in c.get("metadata", {})
                   .get("tags", [])]
    target.write_text(json.dumps(nb, indent=1), encoding="utf-8")


def _descendants(pid: int) -> list:
    import psutil
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _stop(proc: subprocess.Popen, base: str, token: str) -> None:
    """Shut JupyterLab down (kernels first), then kill whatever it started that is left."""
    import psutil
    started = _descendants(proc.pid)  # the kernel and the kernel's meshcat server
    try:
        req = urllib.request.Request(f"{base}/api/shutdown?token={token}", method="POST")
        urllib.request.urlopen(req, timeout=10)
        proc.wait(20)
    except (OSError, subprocess.TimeoutExpired):
        pass
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    for p in started:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(started, timeout=10)


@pytest.fixture
def lab(tmp_path: Path):
    """(url of the notebook in JupyterLab, server log path) for a server running on loopback."""
    if not CHROMIUM.exists():
        pytest.skip("no /usr/bin/chromium (apt-get install chromium)")
    root = tmp_path / "notebooks"
    root.mkdir()
    _copy_notebook(root / NOTEBOOK.name)
    settings = tmp_path / "lab-settings"
    news = settings / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text(json.dumps({"fetchNews": "false", "checkForUpdates": False}))
    port, token = _free_port(), secrets.token_hex(16)
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(tmp_path / "jupyter-config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "jupyter-runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings),
               JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "lab-workspaces"),
               SPCP_FAST="1", SPCP_WORKDIR=str(tmp_path / "work"), MPLBACKEND="Agg",
               OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    log = tmp_path / "jupyterlab.log"
    args = [sys.executable, "-m", "jupyterlab", "--no-browser", "--ServerApp.ip=127.0.0.1",
            f"--ServerApp.port={port}", "--ServerApp.port_retries=0",
            f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
            "--LabApp.news_url=None", "--LabApp.extension_manager=readonly",
            "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"]
    if os.geteuid() == 0:  # CI containers run as root
        args.append("--allow-root")
    with open(log, "w") as out:
        proc = subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + SERVER_START_S
        while True:
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"JupyterLab did not start:\n{log.read_text()[-3000:]}")
            try:
                urllib.request.urlopen(f"{base}/api/status?token={token}", timeout=2)
                break
            except OSError:
                time.sleep(0.5)
        yield f"{base}/lab/tree/{NOTEBOOK.name}?token={token}", log
    finally:
        _stop(proc, base, token)


def _wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.5, detail=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}"
                + (f" ({detail()})" if detail else ""))


def _kernel_idle(page) -> bool:
    status = page.locator(".jp-StatusBar-Item", has_text="|")
    return status.count() > 0 and "Idle" in status.first.inner_text()


def _notebook_done(page) -> bool:
    """True once the last code cell has run; fails at once on a traceback.

    JupyterLab renders only the cells near the view, so prompts of others read empty; Run All
    ends on the last cell, which is then in view.
    """
    trace = page.locator(".jp-OutputArea-output", has_text="Traceback")
    if trace.count():
        pytest.fail(f"a notebook cell failed:\n{trace.first.inner_text()[-3000:]}")
    prompts = [p.strip() for p in
               page.locator(".jp-CodeCell .jp-InputPrompt").all_inner_texts() if p.strip()]
    return bool(prompts) and prompts[-1][1:-2].isdigit() and "[*]:" not in prompts


def _drag(page, label: str, target) -> None:
    """Drag the handle of the ipywidgets slider labelled ``label`` with the mouse, to the
    fraction ``target(current_fraction)`` of its track."""
    slider = page.locator(".widget-hslider", has_text=label)
    handle = slider.locator(".noUi-handle")
    handle.scroll_into_view_if_needed()
    track = slider.locator(".noUi-base").bounding_box()
    box = handle.bounding_box()
    x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    x1 = track["x"] + track["width"] * target((x0 - track["x"]) / track["width"])
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y0, steps=10)
    page.mouse.up()


def test_slider_changes_f1_and_the_meshcat_canvas(lab) -> None:
    from playwright.sync_api import sync_playwright

    url, log = lab
    page = None
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
                                     headless=True)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1100})
            page.set_default_timeout(60_000)
            page.goto(url)
            page.wait_for_selector(".jp-Notebook")
            _wait_for(lambda: _kernel_idle(page), 90, "the kernel to start")
            page.locator("li.lm-MenuBar-item", has_text="Run").click()
            page.locator("li.lm-Menu-item[data-command='runmenu:run-all']").click()
            f1 = page.locator(".widget-html", has_text="f1 color RMSE")
            f1.wait_for(timeout=NOTEBOOK_RUN_S * 1000)
            _wait_for(lambda: _notebook_done(page) and _kernel_idle(page), NOTEBOOK_RUN_S,
                      "all cells to finish",
                      detail=lambda: page.locator(".jp-CodeCell .jp-InputPrompt")
                      .all_inner_texts())

            # Back to the initial raster (gun on everywhere), whatever the notebook adopted;
            # a control point in the middle of the path (its ends run off the part).
            page.locator(".widget-button", has_text="reset").click()
            _drag(page, "control point", lambda frac: 0.5)
            frame = page.locator(".spcp-meshcat iframe")
            frame.scroll_into_view_if_needed()
            page.frame_locator(".spcp-meshcat iframe").locator("canvas").first.wait_for()
            # the scene is up to date once two frames in a row look the same
            shots = [frame.screenshot()]
            _wait_for(lambda: shots.append(frame.screenshot()) or shots[-1] == shots[-2],
                      CHANGE_S, "the meshcat view to settle", poll_s=1.0)
            before_shot, before_f1 = shots[-1], f1.inner_text()

            # the height: to whichever of 20 % / 80 % of the track is farther away
            _drag(page, "height (mm)", lambda frac: 0.2 if frac > 0.5 else 0.8)

            after_f1 = _wait_for(lambda: (t := f1.inner_text()) != before_f1 and t, CHANGE_S,
                                 "the f1 label to change")
            assert after_f1 != before_f1
            after_shot = _wait_for(lambda: (b := frame.screenshot()) != before_shot and b,
                                   CHANGE_S, "the meshcat canvas to change")
            assert after_shot != before_shot
            # kept beside the server log for a look
            log.with_name("meshcat_before.png").write_bytes(before_shot)
            log.with_name("meshcat_after.png").write_bytes(after_shot)
            page.screenshot(path=str(log.with_name("lab.png")))
        except BaseException:
            print(log.read_text()[-3000:])
            if page is not None:
                page.screenshot(path=str(log.with_name("failure.png")))
                print("screenshot:", log.with_name("failure.png"))
            raise
        finally:
            browser.close()
