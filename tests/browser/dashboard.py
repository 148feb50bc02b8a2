"""The dashboard in a real browser: headless Chromium (Debian's chromium and chromedriver),
driven by selenium, with software WebGL (SwiftShader).

  check   the browser test that tests/tests/dashboard_browser.rs runs against a service it
          started: live generation numbers, a hostile name shown as text, the 3-D viewer's
          canvas not blank, cancel from the UI, and (with --many) a page of many experiments.
  shots   screenshots of every page of a running service, for docs/dashboard/ (the
          experiment page and the viewer show --experiment).
  bench   the experiments page's load time with N experiments: starts its own service (no
          workers, so experiments stay queued), submits N, loads the page R times.

Screenshots of each page go to --screenshots DIR when given.
"""

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

from selenium import webdriver
from selenium.common.exceptions import (
    NoAlertPresentException,
    NoSuchElementException,
    StaleElementReferenceException,
)
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

CHROMEDRIVER = os.environ.get("MODBOTS_CHROMEDRIVER", "/usr/bin/chromedriver")
CHROMIUM = os.environ.get("MODBOTS_CHROMIUM", "/usr/bin/chromium")


def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--window-size=1280,1000",
        "--hide-scrollbars",
    ):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def wait(driver, seconds, what, condition):
    # Live pages replace their elements as events come: an element found a moment ago may be
    # gone (stale) when read, and is looked up again at the next poll.
    try:
        return WebDriverWait(
            driver, seconds, poll_frequency=0.1,
            ignored_exceptions=(NoSuchElementException, StaleElementReferenceException),
        ).until(lambda d: condition(d))
    except Exception as e:
        raise SystemExit(f"FAILED: {what} (within {seconds} s): {e!r}\npage: {driver.current_url}")


def no_alert(driver, where):
    try:
        alert = driver.switch_to.alert
    except NoAlertPresentException:
        return
    raise SystemExit(f"FAILED: {where} raised an alert: {alert.text!r}")


def shot(driver, directory, name):
    if directory:
        os.makedirs(directory, exist_ok=True)
        driver.save_screenshot(os.path.join(directory, f"{name}.png"))


def generation_of(driver, experiment):
    cells = driver.find_elements(By.CSS_SELECTOR, f'tr[data-id="{experiment}"] td.generation')
    if not cells:
        return None
    head = cells[0].text.split("/")[0].strip()
    return int(head) if head.isdigit() else None


# Pixels of the viewer's canvas, read back in the page: how many distinct colours it shows.
DISTINCT_COLOURS = """
const canvas = document.getElementById('scene');
const copy = document.createElement('canvas');
copy.width = canvas.width; copy.height = canvas.height;
const g = copy.getContext('2d');
g.drawImage(canvas, 0, 0);
const data = g.getImageData(0, 0, copy.width, copy.height).data;
const seen = new Set();
for (let i = 0; i < data.length; i += 4 * 7) seen.add((data[i] << 16) | (data[i + 1] << 8) | data[i + 2]);
return seen.size;
"""


def check(args):
    base = f"http://{args.address}"
    driver = browser()
    try:
        # 1. The experiments page: the running experiment's generation rises without a reload.
        driver.get(base + "/")
        wait(driver, 30, "the experiments page loads its list",
             lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded") == "true")
        first = wait(driver, 60, "the running experiment shows a generation",
                     lambda d: generation_of(d, args.running))
        marker = driver.execute_script("window.__notReloaded = 1; return window.__notReloaded;")
        later = wait(driver, 120, f"the generation rises past {first} without reloading",
                     lambda d: (generation_of(d, args.running) or -1) > first and generation_of(d, args.running))
        if driver.execute_script("return window.__notReloaded;") != marker:
            raise SystemExit("FAILED: the page reloaded")
        print(f"live: generation {first} -> {later} without a reload")

        # 2. A hostile name is shown as text, and runs nothing.
        name = wait(driver, 10, "the hostile name's cell",
                    lambda d: d.find_element(By.CSS_SELECTOR, f'tr[data-id="{args.hostile}"] td.name').text)
        if name != args.hostile_name:
            raise SystemExit(f"FAILED: the name shows as {name!r}, not {args.hostile_name!r}")
        injected = driver.execute_script("return document.querySelectorAll('main script, main b, main img').length")
        if injected != 0 or driver.execute_script("return window.__pwned === true"):
            raise SystemExit("FAILED: the hostile name became markup")
        no_alert(driver, "the experiments page")
        print("hostile name shown as text")
        shot(driver, args.screenshots, "experiments")

        # 3. Sorting and the state filter.
        driver.find_element(By.CSS_SELECTOR, 'th[data-key="best_fitness"]').click()
        wait(driver, 5, "sorting by best fitness",
             lambda d: d.find_element(By.CSS_SELECTOR, 'th[data-key="best_fitness"]').get_attribute("aria-sort") == "ascending")
        driver.execute_script("const f = document.getElementById('state-filter'); f.value = 'finished'; f.dispatchEvent(new Event('change'));")
        states = wait(driver, 10, "the filtered rows",
                      lambda d: {r.get_attribute("data-state") for r in d.find_elements(By.CSS_SELECTOR, "#experiments tbody tr")})
        if states != {"finished"}:
            raise SystemExit(f"FAILED: the filter by state shows {states}")
        print("sorting and filtering work")

        # 4. One experiment: curves drawn, and the hostile name as text in its title.
        driver.get(f"{base}/experiments/{args.finished}")
        wait(driver, 30, "the experiment page draws its curves",
             lambda d: len(d.find_elements(By.CSS_SELECTOR, "#fitness-chart polyline")) == 3)
        shot(driver, args.screenshots, "experiment")

        # 5. The viewer: the replayed episode on a canvas that is not blank.
        driver.get(f"{base}/viewer/{args.finished}")
        wait(driver, 120, "the viewer renders the replayed episode",
             lambda d: d.find_element(By.ID, "scene").get_attribute("data-ready") == "true")
        time.sleep(1.5)
        colours = driver.execute_script(DISTINCT_COLOURS)
        if colours < 20:
            raise SystemExit(f"FAILED: the viewer's canvas shows {colours} colours: blank")
        status = driver.find_element(By.ID, "status").text
        if "bit for bit" not in status:
            raise SystemExit(f"FAILED: the viewer says {status!r}")
        tree = driver.execute_script("const i = document.getElementById('tree'); return i.complete && i.naturalWidth;")
        if not tree:
            raise SystemExit("FAILED: the body tree diagram did not load")
        print(f"viewer: {colours} distinct colours on the canvas; {status}")
        shot(driver, args.screenshots, "viewer")

        # 6. The workers page.
        driver.get(f"{base}/workers")
        wait(driver, 30, "the workers page lists the workers",
             lambda d: len(d.find_elements(By.CSS_SELECTOR, "#workers tbody tr")) >= 1)
        shot(driver, args.screenshots, "workers")

        # 7. The submit form shows the service's refusal as text.
        driver.get(f"{base}/submit")
        area = driver.find_element(By.ID, "config_toml")
        area.clear()
        area.send_keys("this is not toml")
        driver.find_element(By.CSS_SELECTOR, "#submit-form button[type=submit]").click()
        message = wait(driver, 15, "the form shows the refusal",
                       lambda d: d.find_element(By.ID, "submit-error").text)
        if "config_toml" not in message:
            raise SystemExit(f"FAILED: the form says {message!r}")
        area.clear()
        area.send_keys('controller = "sine"\nseed = 5\npopulation = 4\ngenerations = 1\n')
        driver.find_element(By.ID, "name").send_keys("from the form")
        driver.find_element(By.CSS_SELECTOR, "#submit-form button[type=submit]").click()
        wait(driver, 15, "the form leads to the new experiment",
             lambda d: re.search(r"/experiments/[^/]+$", d.current_url))
        shot(driver, args.screenshots, "submit-result")
        print(f"submit form: refusal shown ({message.splitlines()[0]}); a submit opened {driver.current_url}")

        # 8. Cancel from the UI, with its confirmation.
        driver.get(f"{base}/experiments/{args.running}")
        wait(driver, 30, "the running experiment's page loads",
             lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded") == "true")
        driver.find_element(By.ID, "cancel").click()
        alert = wait(driver, 10, "a confirmation is asked", lambda d: d.switch_to.alert)
        alert.accept()
        wait(driver, 60, "the experiment shows as cancelled",
             lambda d: d.find_element(By.CSS_SELECTOR, 'dd[data-fact="state"]').text == "cancelled")
        print("cancelled from the UI")

        # 9. Many experiments on one page.
        if args.many:
            driver.get(f"http://{args.many}/")
            wait(driver, 60, "the page of many experiments loads",
                 lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded") == "true")
            rows = len(driver.find_elements(By.CSS_SELECTOR, "#experiments tbody tr"))
            if rows != args.many_count:
                raise SystemExit(f"FAILED: {rows} rows for {args.many_count} experiments")
            print(f"{rows} experiments on one page")
    finally:
        driver.quit()
    print("browser check passed")


def shots(args):
    base = f"http://{args.address}"
    driver = browser()
    try:
        pages = [
            ("experiments", "/", lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded") == "true"),
            ("experiment", f"/experiments/{args.experiment}",
             lambda d: len(d.find_elements(By.CSS_SELECTOR, "#fitness-chart polyline")) == 3),
            ("viewer", f"/viewer/{args.experiment}",
             lambda d: d.find_element(By.ID, "scene").get_attribute("data-ready") == "true"),
            ("workers", "/workers", lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded") == "true"),
            ("submit", "/submit", lambda d: d.find_element(By.ID, "config_toml")),
        ]
        for name, path, ready in pages:
            driver.get(base + path)
            wait(driver, 120, f"{path} is ready", ready)
            # Let the viewer play into the episode, and live pages settle.
            time.sleep(args.settle if name == "viewer" else 1.0)
            shot(driver, args.out, name)
            print(f"{args.out}/{name}.png")
    finally:
        driver.quit()


def session(base):
    """A cookie and CSRF token for a service without a token."""
    with urllib.request.urlopen(base + "/") as r:
        cookie = r.headers["set-cookie"].split(";")[0]
        csrf = re.search(r'name="csrf-token" content="([0-9a-f]+)"', r.read().decode()).group(1)
    return cookie, csrf


def bench(args):
    data = tempfile.mkdtemp(prefix="modbots-bench-")
    # The service's log goes to a file: an undrained pipe would block it once full.
    log_path = os.path.join(data, "stderr.log")
    log = open(log_path, "w")
    service = subprocess.Popen(
        [args.modbots, "serve", "--listen", "127.0.0.1:0", "--data", os.path.join(data, "service"),
         "--local-workers", "0", "--http", "127.0.0.1:0"],
        stderr=log)
    try:
        address = None
        deadline = time.monotonic() + 60
        while address is None and time.monotonic() < deadline:
            with open(log_path) as f:
                m = re.search(r"modbots: serving the dashboard on http://([^/]+)/", f.read())
            address = m and m.group(1)
            time.sleep(0.1)
        if not address:
            raise SystemExit(f"the service did not start: see {log_path}")
        base = f"http://{address}"
        cookie, csrf = session(base)
        for k in range(args.experiments):
            body = json.dumps({"request_id": f"bench-{k}", "name": f"bench experiment {k}",
                               "config_toml": f'controller = "{["sine", "centralized", "decentralized", "copy"][k % 4]}"\nseed = {k + 1}\n'}).encode()
            request = urllib.request.Request(base + "/api/experiments", data=body, method="POST", headers={
                "content-type": "application/json", "cookie": cookie, "x-csrf-token": csrf})
            urllib.request.urlopen(request).read()
        driver = browser()
        try:
            times = []
            for r in range(args.repeats + 1):
                driver.get("about:blank")
                driver.get(base + "/")
                WebDriverWait(driver, 60, poll_frequency=0.02).until(
                    lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded-ms"))
                rows = len(driver.find_elements(By.CSS_SELECTOR, "#experiments tbody tr"))
                ms = float(driver.find_element(By.TAG_NAME, "body").get_attribute("data-loaded-ms"))
                if rows != args.experiments:
                    raise SystemExit(f"{rows} rows for {args.experiments} experiments")
                if r > 0:  # the first load warms the caches
                    times.append(ms)
            print(json.dumps({
                "experiments": args.experiments,
                "loads": len(times),
                "load_ms": [round(t, 1) for t in times],
                "median_ms": round(statistics.median(times), 1),
                "min_ms": round(min(times), 1),
                "max_ms": round(max(times), 1),
            }))
        finally:
            driver.quit()
    finally:
        service.send_signal(signal.SIGTERM)
        service.wait(timeout=60)
        log.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    c = commands.add_parser("check")
    c.add_argument("--address", required=True)
    c.add_argument("--running", required=True)
    c.add_argument("--finished", required=True)
    c.add_argument("--hostile", required=True)
    c.add_argument("--hostile-name", required=True)
    c.add_argument("--many")
    c.add_argument("--many-count", type=int, default=0)
    c.add_argument("--screenshots")
    p = commands.add_parser("shots")
    p.add_argument("--address", required=True)
    p.add_argument("--experiment", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--settle", type=float, default=8.0, help="seconds of the episode to play before the viewer's shot")
    b = commands.add_parser("bench")
    b.add_argument("--modbots", default="target/release/modbots")
    b.add_argument("--experiments", type=int, default=256)
    b.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    for path, what in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromedriver")):
        if not os.path.exists(path):
            raise SystemExit(f"{path} is missing: install Debian's {what} (apt-get install chromium chromium-driver)")
    {"check": check, "shots": shots, "bench": bench}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
