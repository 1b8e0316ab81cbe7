"""The trajectory editor in a real browser: JupyterLab + headless Chromium, driven by Playwright.

JupyterLab serves a temporary copy of notebooks/09_trajectory_editor.ipynb (fast mode) on
127.0.0.1 with a token and throwaway config, runtime and settings folders. Chromium opens it
and runs all cells (the notebook leaves its editor open). Then, in a 1280 px and a 1500 px
window (JupyterLab's default layout, the file browser open beside the notebook), the test
checks that no control of the panel is clipped, in every tab of it: each control's box lies
inside the notebook's output area and inside every ancestor that clips its overflow, and no
label or readout is cut short (its text wider than its box); and that the meshcat view is
framed on the part (every projected point of the part, and of the target copy beside it,
inside the canvas, covering a sizeable share of it). At 1500 px it drags the height slider of
a control point on the gun-on part of the path and checks that the f1 label changed and that
the part's predicted colors changed: the color buffer of the workpiece's point cloud in the
meshcat page, not only the path. Every wait is bounded; the server, its kernel and the
kernel's meshcat server are stopped at the end (closing the editor with them).

Screenshots (``editor_1280.png``, ``editor_1500.png``, one per tab, and the meshcat view
before and after the drag) go beside the server log in the test's temporary folder and, with
``SPCP_SCREENSHOTS=DIR``, there too. Skips (not fails) only when /usr/bin/chromium is absent
(``.ci/run`` installs it).
"""
from __future__ import annotations

import contextlib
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


def _copy_notebook(source: Path, target: Path) -> None:
    target.write_text(source.read_text(encoding="utf-8"), encoding="utf-8")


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
    with serve_lab(tmp_path, NOTEBOOK) as served:
        yield served


@contextlib.contextmanager
def serve_lab(tmp_path: Path, notebook: Path, *, mpl_backend: str = "Agg"):
    """JupyterLab on loopback serving a copy of ``notebook``; yields (url, server log)."""
    root = tmp_path / "notebooks"
    root.mkdir()
    _copy_notebook(notebook, root / notebook.name)
    settings = tmp_path / "lab-settings"
    news = settings / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text(json.dumps({"fetchNews": "false", "checkForUpdates": False}))
    port, token = _free_port(), secrets.token_hex(16)
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(tmp_path / "jupyter-config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "jupyter-runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings),
               JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "lab-workspaces"),
               SPCP_FAST="1", SPCP_WORKDIR=str(tmp_path / "work"), MPLBACKEND=mpl_backend,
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
                raise RuntimeError(f"JupyterLab did not start:\n{log.read_text()[-3000:]}")
            try:
                urllib.request.urlopen(f"{base}/api/status?token={token}", timeout=2)
                break
            except OSError:
                time.sleep(0.5)
        yield f"{base}/lab/tree/{notebook.name}?token={token}", log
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


#: In the meshcat page: a cloud's color buffer (the workpiece's, or the node named), and where
#: its points land on the canvas (projected by the live camera; a 32 x 32 grid of cells over
#: the canvas).
WORKPIECE_JS = """(name) => {
  const node = viewer.scene_tree.find(["meshcat", "spcp", name || "workpiece"]);
  let geom = null, obj = null;
  node.object.traverse(o => { if (!geom && o.geometry && o.geometry.attributes &&
                                  o.geometry.attributes.color) { geom = o.geometry; obj = o; } });
  if (!geom) return null;
  viewer.camera.updateMatrixWorld();
  obj.updateMatrixWorld();
  const M = obj.matrixWorld.elements, V = viewer.camera.matrixWorldInverse.elements,
        P = viewer.camera.projectionMatrix.elements;
  const mul = (A, v) => [0, 1, 2, 3].map(r => A[r] * v[0] + A[4 + r] * v[1] + A[8 + r] * v[2]
                                              + A[12 + r] * v[3]);
  const pos = geom.attributes.position.array, n = pos.length / 3, cells = new Set();
  let inside = 0, xmin = 9, xmax = -9, ymin = 9, ymax = -9;
  for (let i = 0; i < n; i += 1) {
    const c = mul(P, mul(V, mul(M, [pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], 1])));
    const x = c[0] / c[3], y = c[1] / c[3];
    if (c[3] <= 0 || Math.abs(x) > 1 || Math.abs(y) > 1) continue;
    inside += 1;
    xmin = Math.min(xmin, x); xmax = Math.max(xmax, x);
    ymin = Math.min(ymin, y); ymax = Math.max(ymax, y);
    cells.add(Math.floor((x + 1) * 16) * 32 + Math.floor((y + 1) * 16));
  }
  return {colors: Array.from(geom.attributes.color.array), n: n, inside: inside,
          cells: cells.size / 1024, width: (xmax - xmin) / 2, height: (ymax - ymin) / 2};
}"""


def _meshcat_frame(page):
    return page.locator(".spcp-meshcat iframe").element_handle().content_frame()


def _save_screens(log: Path, shots: dict[str, bytes]) -> None:
    """Beside the server log, and under $SPCP_SCREENSHOTS when set."""
    dirs = [log.parent] + ([Path(os.environ["SPCP_SCREENSHOTS"])]
                           if os.environ.get("SPCP_SCREENSHOTS") else [])
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
        for name, png in shots.items():
            (d / name).write_bytes(png)


def run_all(page, url: str) -> None:
    """Open the notebook, Run All, wait until every cell ran and the kernel is idle."""
    page.goto(url)
    page.wait_for_selector(".jp-Notebook")
    _wait_for(lambda: _kernel_idle(page), 90, "the kernel to start")
    page.locator("li.lm-MenuBar-item", has_text="Run").click()
    page.locator("li.lm-Menu-item[data-command='runmenu:run-all']").click()
    _wait_for(lambda: _notebook_done(page) and _kernel_idle(page), NOTEBOOK_RUN_S,
              "all cells to finish",
              detail=lambda: page.locator(".jp-CodeCell .jp-InputPrompt").all_inner_texts())


#: In the page: every visible control of the editor panel whose box leaves the notebook's
#: output area or an ancestor that clips its overflow, and every label or readout whose text is
#: wider than its box (cut short, e.g. with an ellipsis).
CLIPPED_JS = """(panel) => {
  const out = [], area = panel.getBoundingClientRect();
  const controls = panel.querySelectorAll(
    ".widget-button, .widget-toggle-button, .widget-slider, .widget-hslider, .widget-dropdown," +
    " .widget-text, .widget-checkbox, .widget-html, .widget-label, .widget-readout," +
    " .widget-play, .widget-image, .widget-inline-hbox, .lm-TabBar-tab, .spcp-meshcat," +
    " select, input, button, label");
  const describe = (e) => (e.className && e.className.baseVal === undefined ?
      String(e.className) : e.tagName) + " '" + (e.innerText || e.value || "").trim()
      .slice(0, 40) + "'";
  for (const el of controls) {
    const r = el.getBoundingClientRect();
    if (r.width === 0 || r.height === 0 || el.closest(".lm-mod-hidden, [hidden]")) continue;
    const st = getComputedStyle(el);
    if (st.visibility === "hidden" || st.display === "none") continue;
    if (r.left < area.left - 1 || r.right > area.right + 1)
      out.push(describe(el) + " leaves the output area: " + Math.round(r.left) + ".." +
               Math.round(r.right) + " of " + Math.round(area.left) + ".." +
               Math.round(area.right));
    for (let a = el.parentElement; a && a !== panel.parentElement; a = a.parentElement) {
      const s = getComputedStyle(a), b = a.getBoundingClientRect();
      const clipX = s.overflowX !== "visible", clipY = s.overflowY !== "visible";
      if ((clipX && (r.left < b.left - 1 || r.right > b.right + 1)) ||
          (clipY && (r.top < b.top - 1 || r.bottom > b.bottom + 1))) {
        out.push(describe(el) + " is clipped by " + describe(a) + " (overflow " +
                 s.overflowX + "/" + s.overflowY + ")");
        break;
      }
    }
    const text = el.matches(".widget-label, .widget-readout, button, label, .widget-html-content");
    if (text && el.scrollWidth > el.clientWidth + 1)
      out.push(describe(el) + " is cut short: text " + el.scrollWidth + " px in " +
               el.clientWidth + " px");
  }
  return out;
}"""


def _panel(page):
    """The notebook output area that holds the editor."""
    return page.locator(".spcp-meshcat").locator(
        "xpath=ancestor::div[contains(@class,'jp-OutputArea-output')][1]")


def _settled(frame, what: str) -> bytes:
    """A screenshot of ``frame`` once two in a row look the same."""
    shots = [frame.screenshot()]
    _wait_for(lambda: shots.append(frame.screenshot()) or shots[-1] == shots[-2], CHANGE_S,
              what, poll_s=1.0)
    return shots[-1]


def _check_width(page, width: int, shots: dict[str, bytes]) -> dict:
    """At one window width: nothing clipped in any tab, the part and the target in view."""
    page.set_viewport_size({"width": width, "height": 1100})
    panel = _panel(page)
    panel.scroll_into_view_if_needed()
    time.sleep(1.0)  # JupyterLab relays out on resize
    area = panel.evaluate("e => Math.round(e.getBoundingClientRect().width)")
    over = panel.evaluate("e => e.scrollWidth - e.clientWidth")
    assert over <= 1, f"at {width} px the editor panel scrolls {over} px sideways"
    tabs = page.locator(".spcp-editor .lm-TabBar-tab")
    names = [t.strip() for t in tabs.all_inner_texts()]
    assert names == ["edit", "optimize", "files"], names
    for i, name in enumerate(names):
        tabs.nth(i).click()
        time.sleep(0.3)
        clipped = panel.evaluate(CLIPPED_JS)
        assert not clipped, f"at {width} px ({area} px of output), tab {name}:\n" + \
            "\n".join(clipped)
        if i:
            shots[f"editor_{width}_{name}.png"] = panel.screenshot()
    tabs.nth(0).click()
    frame = page.locator(".spcp-meshcat iframe")
    frame.scroll_into_view_if_needed()
    _settled(frame, f"the meshcat view to settle at {width} px")
    mc = _meshcat_frame(page)
    framing = {}
    for node in ("workpiece", "target_beside"):
        got = _wait_for(lambda node=node: mc.evaluate(WORKPIECE_JS, node), CHANGE_S,
                        f"the {node} in the meshcat scene")
        framing[node] = {k: v for k, v in got.items() if k != "colors"}
        assert got["inside"] == got["n"], (width, node, framing[node])
    print(f"{width} px window, {area} px output area; framing:", framing)
    assert max(framing["workpiece"]["width"], framing["workpiece"]["height"]) > 0.3, framing
    assert framing["workpiece"]["cells"] > 0.03, framing
    panel.scroll_into_view_if_needed()
    shots[f"editor_{width}.png"] = page.screenshot()
    return framing["workpiece"]


def test_panel_fits_at_1280_and_1500_px_and_a_drag_recolors_the_part(lab) -> None:
    from playwright.sync_api import sync_playwright

    url, log = lab
    page = None
    shots: dict[str, bytes] = {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
                                     headless=True)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1100})
            page.set_default_timeout(60_000)
            run_all(page, url)
            f1 = page.locator(".widget-html", has_text="f1 color RMSE")
            f1.wait_for(timeout=30_000)
            for width in (1280, 1500):
                _check_width(page, width, shots)

            # Back to the editor's starting state (gun on over the first half of the path);
            # a control point inside that half, where a height change moves paint.
            page.locator(".widget-button", has_text="reset").click()
            _drag(page, "control point", lambda frac: 0.35)
            frame = page.locator(".spcp-meshcat iframe")
            frame.scroll_into_view_if_needed()
            page.frame_locator(".spcp-meshcat iframe").locator("canvas").first.wait_for()
            before_shot = _settled(frame, "the meshcat view to settle")
            before_f1 = f1.inner_text()
            mc = _meshcat_frame(page)
            before = _wait_for(lambda: mc.evaluate(WORKPIECE_JS), CHANGE_S,
                               "the workpiece in the meshcat scene")

            # the height: to whichever of 20 % / 80 % of the track is farther away
            _drag(page, "height (mm)", lambda frac: 0.2 if frac > 0.5 else 0.8)

            after_f1 = _wait_for(lambda: (t := f1.inner_text()) != before_f1 and t, CHANGE_S,
                                 "the f1 label to change")
            assert after_f1 != before_f1

            def colors_changed():
                now = mc.evaluate(WORKPIECE_JS)
                if now is None or len(now["colors"]) != len(before["colors"]):
                    return None
                d = [abs(a - b) for a, b in zip(now["colors"], before["colors"])]
                moved = sum(max(d[i:i + 3]) > 0.03 for i in range(0, len(d), 3))
                return moved if moved >= 0.01 * before["n"] else None

            moved = _wait_for(colors_changed, CHANGE_S, "the part's predicted colors to change")
            print(f"{moved} of {before['n']} workpiece points changed color; canvas share "
                  f"{before['cells']:.2f}, extent {before['width']:.2f} x {before['height']:.2f}")
            after_shot = _wait_for(lambda: (b := frame.screenshot()) != before_shot and b,
                                   CHANGE_S, "the meshcat canvas to change")
            shots.update({"meshcat_before.png": before_shot, "meshcat_after.png": after_shot})
            _panel(page).scroll_into_view_if_needed()
            shots["editor_lab.png"] = page.screenshot()
        except BaseException:
            print(log.read_text()[-3000:])
            if page is not None:
                shots["failure.png"] = page.screenshot()
                print("screenshot:", log.with_name("failure.png"))
            raise
        finally:
            _save_screens(log, shots)
            browser.close()
