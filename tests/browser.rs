//! The page in a real browser: headless Chromium (Debian's `chromium`, driven through
//! `chromedriver` over WebDriver) against a real coordinator and worker. The map
//! appears, fills in live as jobs finish, hover shows a cell's numbers, click shows the
//! job's energy ledger, and the downloads are valid files. Chromium missing is a
//! failure, not a skip: `scripts/install-test-deps.sh` installs it (`.ci/run` does).

mod common;
use common::*;
use serde_json::{json, Value};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

struct Driver {
    base: String,
    session: String,
    _proc: Proc,
}

impl Driver {
    fn start(dir: &std::path::Path) -> Driver {
        for exe in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
            assert!(
                std::path::Path::new(exe).exists(),
                "{exe} is missing: run scripts/install-test-deps.sh (Debian packages chromium, chromium-driver)"
            );
        }
        let port = free_port();
        let log = dir.join("chromedriver.log");
        let child = Command::new("/usr/bin/chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let proc = Proc { child, log };
        let base = format!("http://127.0.0.1:{port}");
        wait_until(Duration::from_secs(30), "chromedriver", || {
            http().get(format!("{base}/status")).send().ok().is_some_and(|r| r.status().is_success())
        });
        let profile = dir.join("chromium-profile");
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--disable-quic", "--no-first-run", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync", "--window-size=1400,1100",
                     format!("--user-data-dir={}", profile.display())]
        }}}});
        let r: Value = http().post(format!("{base}/session")).json(&caps).send().unwrap().json().unwrap();
        let session = r["value"]["sessionId"].as_str().unwrap_or_else(|| panic!("no session: {r}")).to_string();
        Driver { base, session, _proc: proc }
    }

    fn call(&self, method: &str, path: &str, body: Value) -> Value {
        let url = format!("{}/session/{}{path}", self.base, self.session);
        let c = http();
        let r = match method {
            "GET" => c.get(url),
            "DELETE" => c.delete(url),
            _ => c.post(url).json(&body),
        };
        let v: Value = r.send().unwrap().json().unwrap();
        if v["value"].get("error").is_some() {
            panic!("webdriver {path}: {}", v["value"]);
        }
        v["value"].clone()
    }

    fn js(&self, script: &str) -> Value {
        self.call("POST", "/execute/sync", json!({"script": script, "args": []}))
    }

    fn element(&self, css: &str) -> String {
        let v = self.call("POST", "/element", json!({"using": "css selector", "value": css}));
        v.as_object().unwrap().values().next().unwrap().as_str().unwrap().to_string()
    }

    fn wait_js(&self, what: &str, script: &str, timeout: Duration) {
        let t0 = Instant::now();
        while self.js(script) != json!(true) {
            assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

/// Standard base64 (a WebDriver screenshot).
fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let bytes: Vec<u8> = s.bytes().filter(|c| !c.is_ascii_whitespace() && *c != b'=').collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk.iter().enumerate().fold(0u32, |n, (k, &c)| n | val(c) << (18 - 6 * k));
        for k in 0..chunk.len() - 1 {
            out.push((n >> (16 - 8 * k)) as u8);
        }
    }
    out
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = http().delete(format!("{}/session/{}", self.base, self.session)).send();
    }
}

#[test]
fn the_page_shows_the_map_filling_in_with_hover_click_and_downloads() {
    let d = dir("browser");
    let s = server(&d, "127.0.0.1:0", &["--lease-s", "4"]);
    // The tiny sweep up to 60 m/s: sticking below, fragmentation above, so each φ has a
    // regime boundary to draw.
    let mut spec: Value = serde_json::from_str(include_str!("../examples/sweeps/tiny.json")).unwrap();
    spec["velocities_m_s"] = json!([0.5, 60.0]);
    spec["stability_probe"] = json!(false); // the grid's four cells, counted below
    let id = submit(&s.base, &spec);
    let drv = Driver::start(&d);
    drv.call("POST", "/url", json!({"url": format!("{}/#sweep={id}", s.base)}));
    // The map is there before any job ran: four cells, none finished.
    drv.wait_js("the map", "return document.querySelectorAll('#map .cell').length === 4", Duration::from_secs(30));
    assert_eq!(drv.js("return document.querySelectorAll('#map .cell[data-state=succeeded]').length"), json!(0));
    assert_eq!(drv.js("return document.querySelector('#sweep-table tbody tr') !== null"), json!(true));
    // A worker starts: the cells fill in without a reload (server-sent events).
    let w = worker(&s.base, &d, "w1", &[]);
    drv.js("window.__notReloaded = true; return true");
    drv.wait_js(
        "the map to fill in",
        "return document.querySelectorAll('#map .cell[data-state=succeeded]').length === 4",
        Duration::from_secs(120),
    );
    assert_eq!(drv.js("return window.__notReloaded === true"), json!(true), "filled in live, not reloaded");
    assert_eq!(drv.js("return document.getElementById('live').textContent"), json!("live"));
    // The regime boundaries are drawn, one bar per boundary of the map.
    let map = http().get(format!("{}/api/v1/sweeps/{id}/map", s.base)).send().unwrap().json::<Value>().unwrap();
    let boundaries = map["boundaries"].as_array().unwrap().len();
    assert!(boundaries >= 1, "{map}");
    assert_eq!(drv.js("return document.querySelectorAll('#map .boundary').length"), json!(boundaries));
    // The same map on the centres-φ axis: each column at its aggregates' measured φ.
    drv.js("const s = document.getElementById('phi-axis'); s.value = 'centres'; s.dispatchEvent(new Event('change')); return true");
    drv.wait_js(
        "the centres axis",
        "return document.getElementById('map').textContent.includes('filling factor φ (centres)')",
        Duration::from_secs(20),
    );
    assert_eq!(drv.js("return document.querySelectorAll('#map .cell').length"), json!(4));
    let phis = drv
        .js("return [...new Set([...document.querySelectorAll('#map .cell')].map(c => Number(c.dataset.phi)))].sort()");
    let phis: Vec<f64> = phis.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(phis.len() == 2 && phis[0] > 0.35 && phis[1] > 0.4, "measured centres φ above the outer targets: {phis:?}");
    drv.js("const s = document.getElementById('phi-axis'); s.value = ''; s.dispatchEvent(new Event('change')); return true");
    drv.wait_js(
        "the sweep's own axis",
        "return document.getElementById('map').textContent.includes('filling factor φ (outer)')",
        Duration::from_secs(20),
    );
    let outcomes = drv.js("return [...document.querySelectorAll('#map .cell')].map(c => c.dataset.outcome).sort()");
    assert_eq!(outcomes.as_array().unwrap().len(), 4);
    // Hover: the tooltip shows the cell's numbers.
    let cell = drv.element("#map .cell[data-state=succeeded]");
    let key = "element-6066-11e4-a52e-4f735466cecf";
    drv.call(
        "POST",
        "/actions",
        json!({"actions": [{"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
            "actions": [{"type": "pointerMove", "duration": 0, "origin": {key: cell}, "x": 0, "y": 0}]}]}),
    );
    drv.wait_js("the tooltip", "return !document.getElementById('tooltip').hidden", Duration::from_secs(10));
    let tip = drv.js("return document.getElementById('tooltip').textContent");
    let tip = tip.as_str().unwrap();
    assert!(
        tip.contains("φ = ") && tip.contains("γ = ") && tip.contains("γ₂ = ") && tip.contains("outcome: "),
        "{tip}"
    );
    // Click: the job's detail with the ledger plotted (8 series) and its provenance.
    drv.call("POST", &format!("/element/{cell}/click"), json!({}));
    drv.wait_js("the job detail", "return !document.getElementById('job').hidden", Duration::from_secs(10));
    drv.wait_js(
        "the ledger plot",
        "return document.querySelectorAll('#ledger-plot polyline.series').length === 8",
        Duration::from_secs(10),
    );
    // Issue 31: the map at a usable size: at least 1000 px wide (or the page's width).
    let map_w = drv.js("return document.querySelector('#map svg').getBoundingClientRect().width");
    let page_w = drv.js("return document.querySelector('main').clientWidth");
    assert!(map_w.as_f64().unwrap() >= 999.0_f64.min(page_w.as_f64().unwrap() - 60.0), "{map_w} of {page_w}");
    // Issue 31: round ticks (1, 2 or 5 × 10^k steps, in units of 10^e J), and every
    // legend entry inside the figure.
    for axis in ["y-tick", "x-tick"] {
        let ticks = drv.js(&format!(
            "return [...document.querySelectorAll('#ledger-plot text.{axis}')].map(t => Number(t.textContent))"
        ));
        let ticks: Vec<f64> = ticks.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!(ticks.len() >= 3, "{axis}: {ticks:?}");
        let step = ticks[1] - ticks[0];
        assert!(ticks.windows(2).all(|w| ((w[1] - w[0]) / step - 1.0).abs() < 1e-6), "{axis}: {ticks:?}");
        let mantissa = step / 10f64.powf(step.log10().floor());
        assert!([1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6), "{axis}: a step of {step}: {ticks:?}");
        assert!(ticks.iter().all(|t| ((t / step).round() - t / step).abs() < 1e-6), "{axis}: at multiples: {ticks:?}");
    }
    let overflow = drv
        .js("const svg = document.querySelector('#ledger-plot svg'); const w = svg.viewBox.baseVal.width; \
         return [...svg.querySelectorAll('text.legend')].filter(t => t.getBBox().x + t.getBBox().width > w).length");
    assert_eq!(overflow, json!(0), "a legend entry runs off the ledger plot");
    // Issue 43: every series inside the frame (the negative potentials were drawn below
    // an axis that started at 0, so the terms did not seem to add up to the total).
    let outside =
        drv.js("const svg = document.querySelector('#ledger-plot svg'); const f = svg.querySelector('rect'); \
         const y0 = Number(f.getAttribute('y')), y1 = y0 + Number(f.getAttribute('height')); \
         return [...svg.querySelectorAll('polyline.series')].flatMap(p => p.getAttribute('points').trim().split(' ')) \
           .map(q => Number(q.split(',')[1])).filter(y => y < y0 - 0.5 || y > y1 + 0.5).length");
    assert_eq!(outside, json!(0), "a ledger series runs outside the plot's frame");
    // The whole ledger is a download away (the plot is at most 2000 points).
    drv.wait_js("the ledger CSV link", "return !document.getElementById('ledger-csv').hidden", Duration::from_secs(10));
    let csv_link = drv.js("return document.getElementById('ledger-csv-link').href");
    assert!(csv_link.as_str().unwrap().ends_with("/ledger.csv"), "{csv_link}");
    let ledger_csv = http().get(csv_link.as_str().unwrap()).send().unwrap().text().unwrap();
    let header = ledger_csv.lines().next().unwrap_or("");
    assert!(header.contains("time_s") && header.contains("e_kin") && ledger_csv.lines().count() > 2, "{ledger_csv}");
    let prov = drv.js("return document.getElementById('provenance').textContent");
    assert!(prov.as_str().unwrap().contains("\"backend\": \"cpu\""), "{prov}");
    assert!(drv.js("return document.getElementById('job-title').textContent").as_str().unwrap().contains("succeeded"));
    // Issue 31: the open cell is in the address (`#sweep=ID&job=JOB`), and that address
    // opened afresh (shared, bookmarked, linked from a notebook) shows the same cell.
    let title = drv.js("return document.getElementById('job-title').textContent");
    let hash = drv.js("return location.hash");
    let job_id = title.as_str().unwrap().split_whitespace().nth(1).unwrap().to_string();
    assert_eq!(hash.as_str().unwrap(), format!("#sweep={id}&job={job_id}"), "{hash}");
    let cell_url = drv.js("return location.href");
    drv.call("POST", "/url", json!({"url": "about:blank"}));
    drv.call("POST", "/url", json!({"url": cell_url}));
    drv.wait_js("the cell from its URL", "return !document.getElementById('job').hidden", Duration::from_secs(10));
    assert_eq!(drv.js("return document.getElementById('job-title').textContent"), title);
    // The collision in 3D: its frames drawn on the canvas (pixels, not blank), both
    // bodies' colours, a drag rotates the view, a frame button shows another moment.
    drv.wait_js(
        "the 3D view",
        "return !document.getElementById('view3d-fig').hidden && Number(document.getElementById('view3d').dataset.drawn) > 0",
        Duration::from_secs(20),
    );
    let pixels = "const c = document.getElementById('view3d');         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;         let ink = 0, blue = 0, orange = 0, sum = 0;         for (let i = 0; i < d.length; i += 4) { const [r, g, b] = [d[i], d[i + 1], d[i + 2]];           if (r < 245 || g < 245 || b < 245) ink++; if (b > r + 40) blue++; if (r > b + 40) orange++;           sum = (sum * 31 + r + 7 * g + 13 * b) % 1000000007; }         return [ink, blue, orange, sum];";
    let before = drv.js(pixels);
    let px = |v: &Value, k: usize| v[k].as_u64().unwrap();
    assert!(px(&before, 0) > 2000, "the canvas is drawn: {before}");
    assert!(px(&before, 1) > 200 && px(&before, 2) > 200, "projectile blue and target orange: {before}");
    let frames = drv.js("return [...document.querySelectorAll('#view3d-frames button')].map(b => b.textContent)");
    let frames: Vec<&str> = frames.as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert!(frames.contains(&"touch") && frames.contains(&"end"), "{frames:?}");
    assert_eq!(drv.js("return document.getElementById('view3d').dataset.frame"), json!("end"));
    // Issue 31: fitted to each frame by default, every monomer of the end frame (its
    // fragments flown apart) is on the canvas.
    assert_eq!(drv.js("return document.getElementById('view3d').dataset.outside"), json!("0"));
    let canvas = drv.element("#view3d");
    drv.call(
        "POST",
        "/actions",
        json!({"actions": [{"type": "pointer", "id": "drag", "parameters": {"pointerType": "mouse"}, "actions": [
            {"type": "pointerMove", "duration": 0, "origin": {key: &canvas}, "x": 0, "y": 0},
            {"type": "pointerDown", "button": 0},
            {"type": "pointerMove", "duration": 200, "origin": {key: &canvas}, "x": 90, "y": 40},
            {"type": "pointerUp", "button": 0}]}]}),
    );
    let after = drv.js(pixels);
    assert_ne!(px(&before, 3), px(&after, 3), "dragging rotates the view");
    assert!(px(&after, 0) > 2000, "still drawn after rotating: {after}");
    // A screenshot of the view for docs/ (BOUNCEMAP_DOCS_SCREENSHOTS=1 writes it there).
    if let Some(b64) = drv.call("GET", &format!("/element/{canvas}/screenshot"), json!({})).as_str() {
        let png = decode_base64(b64);
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let _ = std::fs::write(d.join("view3d.png"), &png);
        if std::env::var_os("BOUNCEMAP_DOCS_SCREENSHOTS").is_some() {
            std::fs::write(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/view3d.png"), &png).unwrap();
        }
    }
    drv.js("document.querySelector('#view3d-frames button').click(); return true");
    assert_ne!(drv.js("return document.getElementById('view3d').dataset.frame"), json!("end"), "another frame shown");
    // One click to an OVITO-ready file: the extended XYZ download of all frames.
    let xyz_link = drv.js("return document.getElementById('frames-extxyz').href");
    let xyz = http().get(xyz_link.as_str().unwrap()).send().unwrap().text().unwrap();
    let first = xyz.lines().next().unwrap_or("").parse::<usize>().expect("an atom count");
    assert!(xyz.lines().nth(1).unwrap().contains("Properties=species:S:1:pos:R:3"), "{}", &xyz[..200.min(xyz.len())]);
    assert_eq!(xyz.lines().count(), frames.len() * (first + 2), "one block per frame");
    // A screenshot for whoever debugs this test (not compared to anything).
    if let Some(b64) = drv.call("GET", "/screenshot", json!({})).as_str() {
        let _ = std::fs::write(d.join("page.b64"), b64);
    }
    // Keyboard: a focused cell opens its job with Enter.
    drv.js(
        "document.getElementById('job').hidden = true; document.querySelectorAll('#map .cell')[1].focus(); return true",
    );
    drv.call(
        "POST",
        "/actions",
        json!({"actions": [{"type": "key", "id": "kbd", "actions": [
            {"type": "keyDown", "value": "\u{E007}"}, {"type": "keyUp", "value": "\u{E007}"}]}]}),
    );
    drv.wait_js("Enter to open the job", "return !document.getElementById('job').hidden", Duration::from_secs(10));
    // Everything the page loaded came from the coordinator (no CDN).
    assert_eq!(
        drv.js("return performance.getEntriesByType('resource').every(e => e.name.startsWith(location.origin))"),
        json!(true)
    );
    // Downloads: valid SVG, PNG and CSV.
    let links = drv.js("return ['dl-svg','dl-png','dl-csv'].map(i => document.getElementById(i).href)");
    let get = |u: &Value| http().get(u.as_str().unwrap()).send().unwrap().bytes().unwrap().to_vec();
    let svg = String::from_utf8(get(&links[0])).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>") && svg.matches("<rect").count() > 4);
    let png = get(&links[1]);
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 10_000, "a real picture, {} bytes", png.len());
    let csv = String::from_utf8(get(&links[2])).unwrap();
    assert!(csv.starts_with("job_id,") && csv.lines().count() == 5, "{csv}");
    // `bouncemap plot` gives the same picture as the download.
    let out = d.join("map.svg");
    let st = bin().args(["plot", &id.to_string(), "--server", &s.base, "--out"]).arg(&out).status().unwrap();
    assert!(st.success());
    assert_eq!(std::fs::read_to_string(&out).unwrap(), svg);
    // An adaptive sweep: the page draws its cells of mixed sizes, coarse ones spanning
    // two of the finest each way, and its boundaries.
    let mut adaptive = spec.clone();
    adaptive["name"] = json!("adaptive");
    adaptive["filling_factors"] = json!({"from": 0.3, "to": 0.42, "count": 1});
    adaptive["velocities_m_s"] = json!({"from": 0.5, "to": 60.0, "count": 3, "spacing": "log"});
    adaptive["refine"] = json!({"levels": 1});
    // The kernel's max time, and undecided runs continued up to 4× it: at tiny.json's
    // 2 µs the slow cells are undecided (cut off before the stop rule decides), and an
    // undecided cell is never compared or split.
    adaptive.as_object_mut().unwrap().remove("max_time_s");
    adaptive["extend_undecided"] = json!(4);
    let aid = submit(&s.base, &adaptive);
    drv.call("POST", "/url", json!({"url": format!("{}/#sweep={aid}", s.base)}));
    drv.wait_js(
        "the adaptive sweep selected",
        "return document.getElementById('sweep-title').textContent.includes('adaptive')",
        Duration::from_secs(20),
    );
    // (A coarse cell in the condition: the first sweep's map, 4 finished cells of one
    // size, met "4 finer cells" alone while the page was still loading the new map.)
    drv.wait_js(
        "the adaptive map's finer cells",
        "return document.querySelectorAll('#map .cell[data-span=\"2\"]').length >= 1 && \
         document.querySelectorAll('#map .panel[data-orientation=avg] .cell[data-span=\"1\"][data-state=succeeded]').length >= 4",
        Duration::from_secs(120),
    );
    let sizes = drv.js(
        "return [...new Set([...document.querySelectorAll('#map .panel[data-orientation=avg] .cell')].map(c => Math.round(c.getBoundingClientRect().width)))].length",
    );
    assert!(sizes.as_u64().unwrap() >= 2, "cells of two sizes: {sizes}");
    assert!(drv.js("return document.querySelectorAll('#map .cell[data-span=\"2\"]').length").as_u64().unwrap() >= 1);
    assert!(drv.js("return document.querySelectorAll('#map .boundary').length").as_u64().unwrap() >= 1);
    drop(w);
}

/// With tokens (issue 13, point 8): the page takes `?token=` once, moves it into the
/// tab's session storage and out of the address bar, and keeps working: reads and the
/// live event stream send it in the Authorization header, and no URL the page requests
/// or links to carries it.
#[test]
fn with_tokens_the_page_keeps_the_token_out_of_every_url() {
    let d = dir("browser-token");
    let s =
        server(&d, "127.0.0.1:0", &["--lease-s", "4", "--submit-token", "sub-t0ken", "--worker-token", "wrk-t0ken"]);
    let spec: Value = serde_json::from_str(include_str!("../examples/sweeps/tiny.json")).unwrap();
    let r = http().post(format!("{}/api/v1/sweeps", s.base)).bearer_auth("sub-t0ken").json(&spec).send().unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let id = r.json::<Value>().unwrap()["id"].as_i64().unwrap();
    let drv = Driver::start(&d);
    drv.call("POST", "/url", json!({"url": format!("{}/?token=sub-t0ken#sweep={id}", s.base)}));
    drv.wait_js("the map", "return document.querySelectorAll('#map .cell').length === 4", Duration::from_secs(30));
    assert_eq!(drv.js("return location.search"), json!(""), "the token left the address bar");
    assert_eq!(drv.js("return location.hash"), json!(format!("#sweep={id}")));
    assert_eq!(drv.js("return sessionStorage.getItem('bouncemap-token')"), json!("sub-t0ken"));
    assert_eq!(drv.js("return localStorage.getItem('bouncemap-token')"), json!(null));
    let w = worker(&s.base, &d, "w1", &["--token", "wrk-t0ken"]);
    drv.wait_js(
        "the map to fill in live",
        "return document.querySelectorAll('#map .cell[data-state=succeeded]').length === 4",
        Duration::from_secs(120),
    );
    // Filled in without a reload: the event stream (fetch with the header) is live.
    assert_eq!(drv.js("return document.getElementById('live').textContent"), json!("live"));
    let urls = drv.js("return performance.getEntriesByType('resource').map(e => e.name)");
    let urls = urls.as_array().unwrap();
    assert!(urls.iter().any(|u| u.as_str().unwrap().contains("/map.svg")), "{urls:?}");
    for u in urls {
        assert!(!u.as_str().unwrap().contains("t0ken"), "a URL carries the token: {u}");
    }
    let links = drv.js("return ['dl-svg','dl-png','dl-csv'].map(i => document.getElementById(i).href)");
    assert!(!links.to_string().contains("t0ken"), "{links}");
    drop(w);
}
