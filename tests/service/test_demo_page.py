"""The demo page in headless Chromium against the real ``e3grasp serve`` on loopback, plus its HTTP API.

The server runs as a subprocess with ``--random-init`` and a small ``--input-size``; sample frames come
from a synthetic frame written here and the real frames in ../shared (via ``E3GRASP_SAMPLES_DIR``).
Screenshots land in tests/artifacts/ (git-ignored).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
REAL = REPO.parent / "shared" / "data" / "real" / "nvlabs_6dof_graspnet"
ARTIFACTS = REPO / "tests" / "artifacts"
CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1400,1100",
]
K = {"fx": 300.0, "fy": 300.0, "cx": 159.5, "cy": 119.5}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_synthetic_sample(folder: Path) -> None:
    """A 320×240 frame: a table at 0.6 m with a 6 cm red box standing on it at 0.5 m."""
    folder.mkdir(parents=True)
    depth = np.full((240, 320), 600, np.uint16)  # millimetres
    depth[90:150, 130:190] = 500
    rgb = np.full((240, 320, 3), (150, 120, 90), np.uint8)
    rgb[90:150, 130:190] = (200, 30, 30)
    cv2.imwrite(str(folder / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "depth.png"), depth)
    (folder / "intrinsics.json").write_text(json.dumps({**K, "width": 320, "height": 240, "depth_scale": 0.001}))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    samples = tmp_path_factory.mktemp("samples")
    write_synthetic_sample(samples / "synthetic_box")
    http_port, grpc_port = _free_port(), _free_port()
    env = {**os.environ, "E3GRASP_SAMPLES_DIR": os.pathsep.join([str(samples), str(REAL)])}
    log = (tmp_path_factory.mktemp("log") / "serve.log").open("w+")
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--random-init", "--input-size", "160x120"]
    cmd += ["--host", "127.0.0.1", "--http-port", str(http_port), "--grpc-port", str(grpc_port)]
    cmd += ["--max-batch-size", "1", "--num-threads", "1", "--log-level", "warning"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{http_port}"
    deadline = time.monotonic() + 180  # torch import + warm-up on a busy 2-core machine
    try:
        while True:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"e3grasp serve exited with {proc.returncode}:\n{log.read()[-3000:]}")
            try:
                if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("e3grasp serve did not become ready in 180 s")
            time.sleep(0.3)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _ensure_browser() -> None:
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        subprocess.run(["sh", str(REPO / "scripts" / "install_browser.sh")], check=False, timeout=600)
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip("chromium + chromium-driver not installed and scripts/install_browser.sh could not install them")


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    _ensure_browser()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    driver = webdriver.Chrome(options=options, service=Service(executable_path=str(CHROMEDRIVER)))
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def _open_page(driver, url: str) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(url + "/")
    WebDriverWait(driver, 30).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))


def _screenshot(driver, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(ARTIFACTS / name))


# ----------------------------------------------------------------------------- browser


def test_choose_sample_detect_shows_overlay_and_sortable_table(server: str, browser) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select, WebDriverWait

    _open_page(browser, server)
    choice = "mustard" if (REAL / "mustard").is_dir() else "synthetic_box"
    Select(browser.find_element(By.ID, "sample")).select_by_value(choice)
    assert browser.find_element(By.ID, "fx").get_attribute("value") != ""
    browser.find_element(By.ID, "collision").click()  # untrained weights: keep every grasp for the table
    browser.find_element(By.ID, "detect").click()
    overlay = browser.find_element(By.ID, "overlay")
    WebDriverWait(browser, 60).until(
        lambda d: (
            overlay.get_attribute("data-request-id") and d.execute_script("return arguments[0].naturalWidth", overlay)
        )
    )
    assert browser.execute_script("return arguments[0].naturalWidth", overlay) == (640 if choice == "mustard" else 320)
    assert browser.find_element(By.ID, "error").get_attribute("hidden") is not None
    rows = browser.find_elements(By.CSS_SELECTOR, "#grasps tbody tr")
    assert len(rows) > 0
    timing_names = [
        r.find_elements(By.TAG_NAME, "td")[0].text for r in browser.find_elements(By.CSS_SELECTOR, "#timings tr")
    ]
    assert {"network", "overlay", "total"} <= set(timing_names)
    _screenshot(browser, "demo_page.png")
    # Sorting: score header → descending scores.
    browser.find_element(By.CSS_SELECTOR, "#grasps th[data-key=score]").click()
    scores = [
        float(r.find_elements(By.TAG_NAME, "td")[1].text)
        for r in browser.find_elements(By.CSS_SELECTOR, "#grasps tbody tr")
    ]
    assert scores == sorted(scores, reverse=True)


def test_broken_upload_shows_an_error_on_the_page(server: str, browser, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    broken_rgb = tmp_path / "broken.png"
    broken_rgb.write_bytes(b"\x89PNG\r\n\x1a\n this is not really a PNG")
    depth = tmp_path / "depth.png"
    cv2.imwrite(str(depth), np.full((240, 320), 600, np.uint16))
    _open_page(browser, server)
    browser.find_element(By.ID, "source-upload").click()
    browser.find_element(By.ID, "rgb-file").send_keys(str(broken_rgb))
    browser.find_element(By.ID, "depth-file").send_keys(str(depth))
    browser.find_element(By.ID, "detect").click()
    error = browser.find_element(By.ID, "error")
    WebDriverWait(browser, 60).until(lambda d: error.is_displayed())
    assert error.text.startswith("rgb: ") and "rgb: rgb:" not in error.text, error.text
    _screenshot(browser, "demo_page_error.png")
    # A missing file is caught before anything is sent.
    browser.refresh()
    _open_page(browser, server)
    browser.find_element(By.ID, "source-upload").click()
    browser.find_element(By.ID, "detect").click()
    WebDriverWait(browser, 10).until(lambda d: d.find_element(By.ID, "error").is_displayed())
    assert "rgb: choose" in browser.find_element(By.ID, "error").text


# ----------------------------------------------------------------------------- HTTP API behind the page


def _synthetic_parts(folder: Path) -> dict[str, tuple[str, bytes, str]]:
    meta = {"intrinsics": K, "depth_scale": 0.001, "options": {"max_grasps": 5, "collision_check": False}}
    return {
        "rgb": ("rgb.png", (folder / "rgb.png").read_bytes(), "image/png"),
        "depth": ("depth.png", (folder / "depth.png").read_bytes(), "image/png"),
        "meta": ("meta.json", json.dumps(meta).encode(), "application/json"),
    }


def test_overlay_route_returns_a_png_of_the_input_size(server: str, tmp_path: Path) -> None:
    write_synthetic_sample(tmp_path / "frame")
    response = httpx.post(
        f"{server}/v1/grasps/overlay?heatmap=true", files=_synthetic_parts(tmp_path / "frame"), timeout=60
    )
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (240, 320, 3)
    assert "overlay=" in response.headers["x-timings-ms"]
    assert int(response.headers["x-grasp-count"]) <= 5


def test_overlay_route_rejects_bad_input_naming_the_field(server: str, tmp_path: Path) -> None:
    write_synthetic_sample(tmp_path / "frame")
    parts = _synthetic_parts(tmp_path / "frame")
    parts["meta"] = ("meta.json", json.dumps({"intrinsics": {**K, "fx": -1}}).encode(), "application/json")
    response = httpx.post(f"{server}/v1/grasps/overlay", files=parts, timeout=60)
    assert response.status_code == 422
    assert response.json()["error"]["field"] == "intrinsics.fx"


def test_samples_listing_and_files(server: str) -> None:
    listing = httpx.get(f"{server}/v1/demo/samples", timeout=10).json()["samples"]
    names = [s["name"] for s in listing]
    assert names[0] == "synthetic_box"
    assert listing[0]["intrinsics"] == K and listing[0]["depth_scale"] == 0.001
    rgb = httpx.get(f"{server}{listing[0]['rgb_url']}", timeout=10)
    assert rgb.status_code == 200 and rgb.content.startswith(b"\x89PNG")
    for bad in ("/v1/demo/samples/synthetic_box/intrinsics", "/v1/demo/samples/nope/rgb", "/demo/index.html"):
        assert httpx.get(f"{server}{bad}", timeout=10).status_code == 404, bad
    page = httpx.get(f"{server}/", timeout=10)
    assert page.status_code == 200 and "/demo/demo.js" in page.text
    assert "://" not in page.text  # no CDN: every asset comes from this server


def test_upload_with_an_intrinsics_file_detects(server: str, browser, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    write_synthetic_sample(tmp_path / "frame")
    _open_page(browser, server)
    browser.find_element(By.ID, "source-upload").click()
    browser.find_element(By.ID, "rgb-file").send_keys(str(tmp_path / "frame" / "rgb.png"))
    browser.find_element(By.ID, "depth-file").send_keys(str(tmp_path / "frame" / "depth.png"))
    browser.find_element(By.ID, "intrinsics-file").send_keys(str(tmp_path / "frame" / "intrinsics.json"))
    WebDriverWait(browser, 10).until(lambda d: d.find_element(By.ID, "fx").get_attribute("value") == "300")
    assert browser.find_element(By.ID, "depth-scale").get_attribute("value") == "0.001"
    browser.find_element(By.ID, "collision").click()
    browser.find_element(By.ID, "detect").click()
    overlay = browser.find_element(By.ID, "overlay")
    WebDriverWait(browser, 60).until(lambda d: overlay.get_attribute("data-request-id"))
    assert browser.execute_script("return arguments[0].naturalWidth", overlay) == 320
    assert browser.find_element(By.ID, "error").get_attribute("hidden") is not None
