// Performance of the dashboard in headless Chromium (issue 15, item 4), on a real fleet on
// loopback (tests/web/stack.mjs: erz-sim with one rover at the SDK's camera size, its agent,
// ingest, worker, registry, fleetd serving the built app):
//   - map updates: the fleet page's map with 100 rovers moved on every animation frame
//     (synthetic robots messages fed to the page's live feed), frames per second and frame
//     times (p50, p99, max); and the page's idle frame rate for reference;
//   - camera age: on the Drive page, each frame's age when it is on screen (decoded):
//     browser wall clock minus the frame's capture time, p50 / p99 / max, and frames per second.
// Usage: ERZ_BIN_DIR=build/bin ERZ_WEB_DIR=build/web node bench/web_perf.mjs [--seconds S] [--rovers N] [--json FILE]
import { writeFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import { join } from 'node:path';
import { Stack, repo } from '../tests/web/stack.mjs';

const { chromium } = createRequire(join(repo, 'web', 'package.json'))('playwright-core');
const arg = (name, fallback) => {
  const i = process.argv.indexOf(`--${name}`);
  return i > 0 ? process.argv[i + 1] : fallback;
};
const seconds = Number(arg('seconds', 10));
const mapRovers = Number(arg('rovers', 100));

const quantile = (xs, q) => {
  const s = [...xs].sort((a, b) => a - b);
  return s.length ? s[Math.min(s.length - 1, Math.floor(q * s.length))] : null;
};

// The map on a fleet whose one real rover renders a small camera (the simulator's rendering
// would take the CPU from the browser); the camera on a fleet at the SDK's camera size.
let stack = new Stack({ rovers: 1, frontSize: '320x180', cameraFps: 5 });
let browser;
try {
  await stack.up();
  browser = await chromium.launch({ executablePath: process.env.ERZ_CHROMIUM ?? '/usr/bin/chromium', headless: true,
    args: ['--no-sandbox', '--disable-dev-shm-usage'] });
  const signIn = (user) => stack.signedIn(browser, user);

  // ---- map updates ----
  const page = await signIn('olga');
  await page.locator('#fleet-map .leaflet-image-layer').waitFor();
  if (process.env.BENCH_CSS) await page.addStyleTag({ content: process.env.BENCH_CSS });
  const frames = (inject) => page.evaluate(async ({ seconds, n, inject }) => {
    const map = window.erzMaps.fleet;
    const c = map.getCenter();
    const times = [];
    const js = [];  // milliseconds of script per update (the feed's handling, markers, trails)
    const t0 = performance.now();
    await new Promise((done) => {
      const step = (t) => {
        times.push(t);
        if (inject) {
          const k = (t - t0) / 1000;
          const robots = [];
          for (let i = 0; i < n; i++) {
            // Circles of 15-75 m around the map's centre, each rover at about 1 m/s.
            const r = 0.0004 + 0.0003 * Math.sin(i);  // degrees of latitude
            const a = i / n * 2 * Math.PI + k * 1 / (r * 111000);
            robots.push({ id: `sim-${i}`, online: true, last_seen_unix_s: Date.now() / 1000, mission: null,
              teleop_driver: null, camera_unix_s: null,
              state: { t_unix_s: Date.now() / 1000, lat: c.lat + r * Math.sin(a), lon: c.lng + r * 1.6 * Math.cos(a),
                fix: 'gps', heading_rad: a + Math.PI / 2, battery_pct: 80, speed_mps: 1, mode: i % 3 ? 'mission' : 'teleop',
                mission_id: '', model_version: '', issues: [], teleop_latency_s: null } });
          }
          const j0 = performance.now();
          window.erzFeed.inject({ type: 'robots', robots });
          js.push(performance.now() - j0);
        }
        if (t - t0 < seconds * 1000) requestAnimationFrame(step); else done();
      };
      requestAnimationFrame(step);
    });
    const dt = times.slice(1).map((t, i) => t - times[i]);
    return { frames: times.length, seconds: (times[times.length - 1] - times[0]) / 1000, dt, js };
  }, { seconds, n: mapRovers, inject });
  const summarize = (r) => ({ fps: +(r.frames / r.seconds).toFixed(1), frame_ms_p50: +quantile(r.dt, 0.5).toFixed(1),
    frame_ms_p99: +quantile(r.dt, 0.99).toFixed(1), frame_ms_max: +Math.max(...r.dt).toFixed(1), frames: r.frames,
    ...(r.js.length ? { script_ms_per_update_p50: +quantile(r.js, 0.5).toFixed(2), script_ms_per_update_p99: +quantile(r.js, 0.99).toFixed(2) } : {}) });
  const idle = summarize(await frames(false));
  const busy = summarize(await frames(true));
  const markers = await page.locator('.leaflet-marker-icon').count();
  await page.context().close();

  await stack.down();

  // ---- camera age on the Drive page ----
  stack = new Stack({ rovers: 1, frontSize: '1024x576', cameraFps: 10 });
  await stack.up();
  const gamer = await signIn('gus');
  await gamer.goto(`${stack.url}/#/drive/rover-0`);
  await gamer.locator('.camera-large-box[data-frames]').waitFor({ timeout: 20000 });
  await gamer.evaluate(() => { window.erzCameraAges.length = 0; });
  const t0 = Date.now();
  await gamer.waitForFunction((s) => performance.now() > s, await gamer.evaluate((ms) => performance.now() + ms, seconds * 1000),
    { timeout: seconds * 1000 + 10000, polling: 500 });
  const ages = await gamer.evaluate(() => [...window.erzCameraAges]);
  const camera = { frames: ages.length, fps: +(ages.length / ((Date.now() - t0) / 1000)).toFixed(1),
    age_ms_p50: quantile(ages, 0.5), age_ms_p99: quantile(ages, 0.99), age_ms_max: Math.max(...ages) };
  await gamer.context().close();

  const result = { chromium: browser.version(), map: { rovers: mapRovers, markers, idle, updating_every_frame: busy },
    camera: { size: stack.frontSize, sim_fps: stack.cameraFps, ...camera } };
  console.log(JSON.stringify(result, null, 2));
  const out = arg('json', null);
  if (out) writeFileSync(out, JSON.stringify(result, null, 2) + '\n');
} finally {
  await browser?.close();
  await stack.down();
}
