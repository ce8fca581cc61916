// Opens a served rerun web viewer in headless Chromium, waits until a recording
// is open (and, with --min-tick, has arrived up to that tick) and drawn, takes
// a screenshot and checks what a person would see:
//   - the recording's application id in the viewer (read back from the pixels
//     with tesseract OCR: the viewer draws all its text into a canvas), and
//   - a 3D view region that is not a blank background (edges and variance over
//     a crop of the canvas).
//
// Usage:
//   node tests/browser/screenshot.mjs --check     (are the tools there? exit 0 or 3)
//   node tests/browser/screenshot.mjs --url URL --out shot.png
//        [--app sightline] [--timeout-s 180] [--min-tick N] [--chromium /usr/bin/chromium]
//        [--width 1600] [--height 900] [--crop 0.22,0.10,0.62,0.42]
//
// A served file streams into the viewer over tens of seconds of software
// rendering, and the viewer says nothing of how much is still to come: without
// --min-tick the screenshot may show only the recording's first part. Give the
// episode's last tick (its duration times the tick rate) to see all of it.
//
// The last line on stdout is a JSON verdict. Exit status: 0 all checks passed,
// 1 a check failed, 3 a tool is missing (Chromium, playwright-core, pngjs,
// tesseract), 2 bad arguments.

import { spawnSync } from "node:child_process";
import { existsSync, mkdtempSync, rmSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const CHROMIUM_FLAGS = [
  "--no-sandbox",
  "--headless",
  "--enable-unsafe-swiftshader",
  "--use-angle=swiftshader",
  "--ignore-gpu-blocklist",
  "--disable-background-networking",
  "--disable-component-update",
  "--disable-sync",
  "--disable-quic",
  "--no-first-run",
];

function parseArgs(argv) {
  const args = {
    check: false,
    url: null,
    out: null,
    app: "sightline",
    timeoutS: 180,
    minTick: 0,
    chromium: "/usr/bin/chromium",
    width: 1600,
    height: 900,
    crop: [0.22, 0.1, 0.62, 0.42],
  };
  if (argv[0] === "--check") {
    argv = argv.slice(1);
    args.check = true;
  }
  for (let i = 0; i < argv.length; i += 2) {
    const [flag, value] = [argv[i], argv[i + 1]];
    if (value === undefined) usage(`${flag} needs a value`);
    switch (flag) {
      case "--url": args.url = value; break;
      case "--out": args.out = value; break;
      case "--app": args.app = value; break;
      case "--timeout-s": args.timeoutS = Number(value); break;
      case "--min-tick": args.minTick = Number(value); break;
      case "--chromium": args.chromium = value; break;
      case "--width": args.width = Number(value); break;
      case "--height": args.height = Number(value); break;
      case "--crop": args.crop = value.split(",").map(Number); break;
      default: usage(`unknown flag ${flag}`);
    }
  }
  if (!args.check && (!args.url || !args.out)) usage("--url and --out are required");
  const [x0, y0, x1, y1] = args.crop;
  if (args.crop.length !== 4 || !(0 <= x0 && x0 < x1 && x1 <= 1 && 0 <= y0 && y0 < y1 && y1 <= 1)) {
    usage("--crop wants four fractions x0,y0,x1,y1 with x0 < x1 and y0 < y1");
  }
  if (!(args.timeoutS > 0)) usage("--timeout-s must be positive");
  if (!(Number.isInteger(args.minTick) && args.minTick >= 0)) usage("--min-tick must be a tick, a whole number");
  return args;
}

function usage(message) {
  console.error(`screenshot.mjs: ${message}`);
  process.exit(2);
}

const started = Date.now();
// One screenshot may take longer than Playwright's default 30 s: the viewer is drawn by
// software WebGL, and on a loaded 2-core CI machine a frame took more than that.
const SCREENSHOT_TIMEOUT_MS = 120_000;
const capture = (page) => page.screenshot({ type: "png", timeout: SCREENSHOT_TIMEOUT_MS });
const elapsedS = () => Math.round((Date.now() - started) / 100) / 10;

/// Prints the verdict and exits.
function finish(verdict, code) {
  verdict.elapsed_s = elapsedS();
  console.log(JSON.stringify(verdict));
  process.exit(code);
}

function missing(reason) {
  finish({ ok: false, missing: reason }, 3);
}

/// Mean, standard deviation of luminance and the fraction of edge pixels
/// (a jump of more than 24 levels to the right or below) over a crop of an RGBA image.
function regionStats(png, [fx0, fy0, fx1, fy1]) {
  const x0 = Math.floor(fx0 * png.width), x1 = Math.floor(fx1 * png.width);
  const y0 = Math.floor(fy0 * png.height), y1 = Math.floor(fy1 * png.height);
  const lum = (x, y) => {
    const i = (y * png.width + x) * 4;
    return 0.299 * png.data[i] + 0.587 * png.data[i + 1] + 0.114 * png.data[i + 2];
  };
  let n = 0, sum = 0, sumSq = 0, edges = 0;
  for (let y = y0; y < y1 - 1; y++) {
    for (let x = x0; x < x1 - 1; x++) {
      const v = lum(x, y);
      n++;
      sum += v;
      sumSq += v * v;
      if (Math.abs(v - lum(x + 1, y)) > 24 || Math.abs(v - lum(x, y + 1)) > 24) edges++;
    }
  }
  const mean = sum / n;
  return {
    pixels: n,
    mean: Math.round(mean * 10) / 10,
    stddev: Math.round(Math.sqrt(Math.max(0, sumSq / n - mean * mean)) * 10) / 10,
    edge_fraction: Math.round((edges / n) * 10000) / 10000,
  };
}

/// A grey, inverted (dark text on light), enlarged copy of a crop: what tesseract reads best.
function ocrImage(PNG, png, [fx0, fy0, fx1, fy1], scale) {
  const x0 = Math.floor(fx0 * png.width), y0 = Math.floor(fy0 * png.height);
  const w = Math.floor((fx1 - fx0) * png.width), h = Math.floor((fy1 - fy0) * png.height);
  const out = new PNG({ width: w * scale, height: h * scale });
  for (let y = 0; y < h * scale; y++) {
    for (let x = 0; x < w * scale; x++) {
      // Bilinear sample of the source luminance.
      const sx = x0 + (x + 0.5) / scale - 0.5, sy = y0 + (y + 0.5) / scale - 0.5;
      const ix = Math.max(0, Math.floor(sx)), iy = Math.max(0, Math.floor(sy));
      const tx = Math.min(1, Math.max(0, sx - ix)), ty = Math.min(1, Math.max(0, sy - iy));
      const at = (xx, yy) => {
        const cx = Math.min(png.width - 1, xx), cy = Math.min(png.height - 1, yy);
        const i = (cy * png.width + cx) * 4;
        return 0.299 * png.data[i] + 0.587 * png.data[i + 1] + 0.114 * png.data[i + 2];
      };
      const v =
        (1 - ty) * ((1 - tx) * at(ix, iy) + tx * at(ix + 1, iy)) +
        ty * ((1 - tx) * at(ix, iy + 1) + tx * at(ix + 1, iy + 1));
      const o = (y * w * scale + x) * 4;
      const inv = 255 - Math.round(v);
      out.data[o] = out.data[o + 1] = out.data[o + 2] = inv;
      out.data[o + 3] = 255;
    }
  }
  return PNG.sync.write(out);
}

/// Levenshtein distance between two short strings.
function editDistance(a, b) {
  let prev = Array.from({ length: b.length + 1 }, (_, j) => j);
  for (let i = 1; i <= a.length; i++) {
    const row = [i];
    for (let j = 1; j <= b.length; j++) {
      row.push(Math.min(prev[j] + 1, row[j - 1] + 1, prev[j - 1] + (a[i - 1] === b[j - 1] ? 0 : 1)));
    }
    prev = row;
  }
  return prev[b.length];
}

async function main() {
  const args = parseArgs(process.argv.slice(2));

  // The tools: a missing one is reported as such (exit 3), so the caller can tell it from a failure.
  if (!existsSync(args.chromium)) missing(`Chromium not found at ${args.chromium} (apt-get install -y chromium)`);
  const tesseract = spawnSync("tesseract", ["--version"], { encoding: "utf8" });
  if (tesseract.error) missing("tesseract not found (apt-get install -y tesseract-ocr)");
  let chromium, PNG;
  try {
    ({ chromium } = await import("playwright-core"));
    ({ PNG } = await import("pngjs"));
  } catch (err) {
    missing(`node packages missing (npm ci --prefix tests/browser): ${err.message.split("\n")[0]}`);
  }
  if (args.check) finish({ ok: true }, 0);

  const userDataDir = mkdtempSync(join(tmpdir(), "sightline-chromium-"));
  const consoleErrors = [];
  const verdict = { ok: false, url: args.url, screenshot: args.out, failures: [] };
  let context;
  try {
    try {
      context = await chromium.launchPersistentContext(userDataDir, {
        executablePath: args.chromium,
        headless: true,
        args: CHROMIUM_FLAGS,
        viewport: { width: args.width, height: args.height },
        timeout: 30_000,
      });
    } catch (err) {
      // Chromium is there but broken: a failure, not a reason to skip.
      verdict.failures.push(`Chromium at ${args.chromium} does not start: ${err.message.split("\n")[0]}`);
      rmSync(userDataDir, { recursive: true, force: true });
      finish(verdict, 1);
    }
    const page = context.pages()[0] ?? (await context.newPage());
    page.on("console", (msg) => {
      // First lines only, each once: the offline viewer repeats the same failed fetch many times.
      const line = msg.text().split("\n")[0].slice(0, 300);
      if (msg.type() === "error" && consoleErrors.length < 20 && !consoleErrors.includes(line)) consoleErrors.push(line);
    });
    page.on("pageerror", (err) => consoleErrors.length < 20 && consoleErrors.push(String(err).slice(0, 300)));

    // The viewer keeps its handle to itself; hand it to the page so we can ask what is open.
    await page.route("**/re_viewer.js", async (route) => {
      const response = await route.fetch();
      const body = `${await response.text()}
;(() => {
  const start = wasm_bindgen.WebHandle.prototype.start;
  wasm_bindgen.WebHandle.prototype.start = function (...args) {
    window.__sightline_viewer = this;
    return start.apply(this, args);
  };
})();`;
      await route.fulfill({ response, body });
    });

    const deadline = started + args.timeoutS * 1000;
    const remainingMs = () => Math.max(1000, deadline - Date.now());
    await page.goto(args.url, { waitUntil: "load", timeout: remainingMs() });

    // 1. The viewer has started and has a recording open that holds data on the `tick` timeline.
    let state = {};
    let openedAfterS = null;
    while (Date.now() < deadline) {
      state = await page.evaluate(() => {
        const h = window.__sightline_viewer;
        if (!h) return { started: false };
        if (h.has_panicked()) return { started: true, panicked: h.panic_message() };
        const recording = h.get_active_recording_id() ?? null;
        let range = null;
        if (recording) {
          try {
            range = h.get_timeline_time_range(recording, "tick") ?? null;
          } catch (err) {
            range = null;
          }
        }
        return { started: true, recording, range };
      });
      if (state.recording && openedAfterS === null) openedAfterS = elapsedS();
      if (state.panicked || (state.recording && state.range && state.range.max >= args.minTick)) break;
      await page.waitForTimeout(500);
    }
    verdict.viewer_started = !!state.started;
    verdict.recording_id = state.recording ?? null;
    verdict.tick_range = state.range ?? null;
    verdict.recording_open_after_s = openedAfterS;
    if (args.minTick > 0) verdict.min_tick_after_s = state.range?.max >= args.minTick ? elapsedS() : null;
    if (state.panicked) verdict.failures.push(`the viewer panicked: ${state.panicked}`);
    else if (!state.started) verdict.failures.push("the viewer did not start");
    else if (!state.recording) verdict.failures.push("no recording was opened");
    else if (!state.range) verdict.failures.push("the recording has no data on the `tick` timeline");
    else if (state.range.max < args.minTick) {
      verdict.failures.push(`the recording arrived up to tick ${state.range.max} of ${args.minTick} in time`);
    }

    // 2. The 3D view is drawn: poll screenshots until the crop is not a flat background.
    let png = null, stats = null, shot = null;
    const drawn = (s) => s.edge_fraction >= 0.01 && s.stddev >= 8;
    if (verdict.failures.length === 0) {
      do {
        await page.waitForTimeout(1000);
        shot = await capture(page);
        png = PNG.sync.read(shot);
        stats = regionStats(png, args.crop);
      } while (!drawn(stats) && Date.now() < deadline);
      // A last frame once drawing has settled, for the record.
      await page.waitForTimeout(1500);
      shot = await capture(page);
      png = PNG.sync.read(shot);
      stats = regionStats(png, args.crop);
      verdict.view_3d = { crop: args.crop, ...stats };
      if (!drawn(stats)) {
        verdict.failures.push(
          `the 3D view region looks blank (edge fraction ${stats.edge_fraction} < 0.01 or stddev ${stats.stddev} < 8)`,
        );
      }
    } else {
      shot = await capture(page);
      png = PNG.sync.read(shot);
    }
    writeFileSync(args.out, shot);

    // 3. The application id is on screen: OCR over the left part of the window (the recordings panel).
    // Tesseract misreads a letter or two of the small UI font now and then ("signtine"), so the crop is
    // read at several enlargements and, failing an exact match, a word within two edits of the id counts.
    const ocrPath = join(userDataDir, "ocr.png");
    const app = args.app.toLowerCase();
    const texts = [];
    let match = null;
    for (const scale of [3, 4, 2]) {
      writeFileSync(ocrPath, ocrImage(PNG, png, [0, 0, 0.35, 0.6], scale));
      const ocr = spawnSync("tesseract", [ocrPath, "stdout", "--psm", "11"], { encoding: "utf8", timeout: 60_000 });
      const text = (ocr.stdout ?? "").replace(/\s+/g, " ").trim();
      texts.push(text);
      if (text.toLowerCase().includes(app)) {
        match = { scale, word: args.app, edits: 0 };
        break;
      }
    }
    if (!match) {
      for (const text of texts) {
        for (const word of text.toLowerCase().split(/[^a-z0-9_-]+/)) {
          const edits = editDistance(word, app);
          if (edits <= 2 && (!match || edits < match.edits)) match = { scale: null, word, edits };
        }
      }
    }
    verdict.ocr_text = texts[texts.length - 1].slice(0, 400);
    verdict.ocr_match = match;
    verdict.app_id_on_screen = match !== null;
    if (!verdict.app_id_on_screen) verdict.failures.push(`the application id \`${args.app}\` is not on screen`);

    verdict.console_errors = consoleErrors;
    verdict.ok = verdict.failures.length === 0;
    await context.close();
    context = null;
    rmSync(userDataDir, { recursive: true, force: true });
    finish(verdict, verdict.ok ? 0 : 1);
  } catch (err) {
    verdict.failures.push(`error: ${err.message.split("\n")[0]}`);
    verdict.console_errors = consoleErrors;
    if (context) await context.close().catch(() => {});
    rmSync(userDataDir, { recursive: true, force: true });
    finish(verdict, 1);
  }
}

main();
