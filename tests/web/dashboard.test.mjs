// The web dashboard in a real headless Chromium (Debian's, driven by playwright-core) against a
// real fleet on loopback (stack.mjs). In order, on one stack:
//   sign in; the fleet map shows every rover and a driven rover's marker moves; a gamer drives
//   rover-0 with the keyboard for 10 s (it moves in the simulator's truth), releases the keys
//   (it stops), plays the checkpoint game, and finds the session's episode on Episodes; an
//   operator's "E-stop" stops a rover a gamer drives within 1 s; an operator dispatches a
//   two-waypoint mission by clicking the map and sees it complete; a gamer cannot dispatch;
//   an admin sees users and the audit log and makes and revokes a token; an operator sees a
//   model version, rolls the registry's alias out with the slider and reads an evaluation
//   report with its plot; with fleetd killed, the page shows that the connection is lost.
// Each test saves a screenshot in ERZ_WEB_SHOTS (default: the build dir's web-test/).
//   ERZ_BIN_DIR=build/bin node --test tests/web/dashboard.test.mjs
import { after, before, describe, test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { copyFileSync, mkdirSync, writeFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import { join } from 'node:path';
import { Stack, password, repo, waitFor } from './stack.mjs';

const { chromium } = createRequire(join(repo, 'web', 'package.json'))('playwright-core');
const chromiumPath = process.env.ERZ_CHROMIUM ?? '/usr/bin/chromium';

const stack = new Stack({ rovers: 3 });
const shots = process.env.ERZ_WEB_SHOTS ?? join(stack.bin, '..', 'web-test');
let browser;

const signedIn = (user) => stack.signedIn(browser, user);
const shot = (page, name) => page.screenshot({ path: join(shots, `${name}.png`) });
const moved = (a, b) => Math.hypot(b.x_m - a.x_m, b.y_m - a.y_m);
// The rover's last command is 0/0 (what the fleet controls), and the rover is at rest.
const commandStopped = (t) => t.last_command && t.last_command.linear === 0 && t.last_command.angular === 0;
const atRest = (t) => commandStopped(t) && Math.abs(t.v_mps) < 0.1;
// Wall milliseconds from `t0` until `pred(truth of rover i)`, polled every 20 ms, within `timeoutMs`.
async function msUntil(i, pred, t0, timeoutMs = 3000) {
  await waitFor(`rover-${i}: ${pred.name}`, async () => pred(await stack.truth(i)), timeoutMs, 20);
  return Date.now() - t0;
}

describe('web dashboard', { timeout: 300000 }, () => {
  before(async () => {
    mkdirSync(shots, { recursive: true });
    await stack.up();
    browser = await chromium.launch({ executablePath: chromiumPath, headless: true,
      args: ['--no-sandbox', '--disable-dev-shm-usage'] });
  }, { timeout: 90000 });
  after(async () => {
    await browser?.close();
    await stack.down();
  });

  test('sign in, and a wrong password is refused', async () => {
    const context = await browser.newContext();
    const page = await context.newPage();
    await page.goto(stack.url);
    await page.getByLabel('Username').fill('olga');
    await page.getByLabel('Password').fill('wrong');
    await page.getByRole('button', { name: 'Sign in' }).click();
    await page.getByRole('alert').filter({ hasText: 'Sign-in failed' }).waitFor();
    await page.getByLabel('Password').fill(password);
    await page.getByRole('button', { name: 'Sign in' }).click();
    await page.getByRole('heading', { name: 'Fleet' }).waitFor();
    await page.getByText('olga (operator)').waitFor();
    await shot(page, 'sign-in');
    await context.close();
  });

  test('the fleet map shows every rover and a driven rover\'s marker moves', async () => {
    const page = await signedIn('olga');
    for (let i = 0; i < stack.rovers; i++) {
      await page.locator(`.leaflet-marker-icon[title="rover-${i}"]`).waitFor();
      await page.locator(`tr[data-robot="rover-${i}"]`).waitFor();
    }
    await page.locator('.leaflet-image-layer').waitFor();  // the simulator's map as the base layer
    const marker = page.locator('.leaflet-marker-icon[title="rover-1"]');
    const where = async () => {
      const b = await marker.boundingBox();
      const rot = await marker.locator('.rover-arrow').evaluate((e) => e.style.transform);
      return { x: b.x, y: b.y, rot };
    };
    const before = await where();
    // A gamer drives rover-1 over the API (a curve) while the operator watches the map.
    const token = await stack.login('ida');
    const s = await stack.api('POST', '/api/v1/teleop/sessions', token, { robot: 'rover-1' });
    try {
      await waitFor('rover-1\'s marker to move', async () => {
        await stack.api('POST', `/api/v1/teleop/sessions/${s.id}/command`, token, { linear: 0.8, angular: 0.5 });
        const now = await where();
        return Math.hypot(now.x - before.x, now.y - before.y) > 3 && now.rot !== before.rot;
      }, 15000, 100);
    } finally {
      await stack.api('DELETE', `/api/v1/teleop/sessions/${s.id}`, token);
    }
    await shot(page, 'fleet');
    await page.context().close();
  });

  test('a gamer drives rover-0 with the keyboard, it stops on release, plays the game, and the episode is listed', async () => {
    const page = await signedIn('gus');
    await page.goto(`${stack.url}/#/drive/rover-0`);
    await page.getByRole('status').filter({ hasText: 'You are driving rover-0' }).waitFor();
    await page.locator('.camera-large-box[data-frames]').waitFor();  // live camera frames
    const start = await stack.truth(0);
    await page.keyboard.down('w');
    const t0 = Date.now();
    await waitFor('rover-0 to take the keyboard\'s command', async () =>
      (await stack.truth(0)).last_command?.linear > 0.5, 5000, 50);
    // Held for 10 s; the rover must be moving all along.
    while (Date.now() - t0 < 10000) {
      await page.waitForTimeout(500);
      if (Date.now() - t0 > 3000) assert.ok((await stack.truth(0)).last_command?.linear > 0.5, 'still driving');
    }
    const driven = await stack.truth(0);
    assert.ok(moved(start, driven) > 2, `rover-0 moved ${moved(start, driven).toFixed(2)} m in 10 s`);
    await page.keyboard.up('w');
    const released = Date.now();
    const cmdMs = await msUntil(0, commandStopped, released);
    const restMs = await msUntil(0, atRest, released);
    console.log(`drive: moved ${moved(start, driven).toFixed(1)} m in 10 s; after release: 0/0 at the rover in ` +
      `${cmdMs} ms, at rest in ${restMs} ms`);
    // The HUD shows speed and the round-trip time of the socket's pings.
    await waitFor('the HUD\'s round-trip time', async () =>
      /\d+ ms/.test(await page.locator('[data-hud="Round trip"]').textContent()), 5000);

    // The checkpoint game: start it, see its checkpoints, ask for the SDK's answer.
    await page.getByRole('button', { name: 'Start game' }).click();
    await page.locator('#game-state').filter({ hasText: /playing|won/ }).waitFor({ timeout: 15000 });
    await page.getByRole('table', { name: 'Checkpoints' }).locator('tbody tr').first().waitFor();
    await page.getByRole('button', { name: 'Checkpoint reached' }).click();
    await page.getByRole('status').filter({ hasText: /Checkpoint: .*score \d+/ }).waitFor();
    // Drive to the first checkpoint the way a player does, by the HUD's distance and turn: the
    // agent claims it with the SDK once the rover is within reach, and the score goes up.
    const score = async () => Number((await page.locator('#game-state').textContent()).match(/score (\d+)/)[1]);
    assert.equal(await score(), 0);
    const next = page.locator('tr[data-seq]:not([data-reached])').first();
    // A player's key presses: turn in taps sized by the HUD's turn (the rover turns at about
    // 1 rad/s with a key held; the HUD's heading lags by up to a second, so it settles first),
    // drive ahead in 2 s strokes when facing the checkpoint.
    const press = async (key, ms) => { await page.keyboard.down(key); await page.waitForTimeout(ms); await page.keyboard.up(key); };
    const drivingFrom = Date.now();
    while (await score() === 0) {
      assert.ok(Date.now() - drivingFrom < 100000, 'the first checkpoint reached within 100 s of driving');
      const turn = Number(await next.getAttribute('data-turn-deg'));
      if (process.env.ERZ_WEB_DEBUG) {
        const t = await stack.truth(0);
        console.log(`  d=${await next.getAttribute('data-distance-m')} turn=${turn} x=${t.x_m.toFixed(1)} y=${t.y_m.toFixed(1)} th=${t.theta_rad.toFixed(2)} coll=${t.in_collision}`);
      }
      if (Math.abs(turn) > 15) {
        await press(turn > 0 ? 'd' : 'a', Math.min(2500, Math.abs(turn) / 57 * 1000 * 0.8));
        await page.waitForTimeout(1200);
      } else {
        await press('w', 2000);
        await page.waitForTimeout(300);
      }
    }
    await page.getByRole('button', { name: 'Checkpoint reached' }).click();
    await page.getByRole('status').filter({ hasText: /Checkpoint: .*score [1-9]\d*/ }).waitFor();
    console.log(`game: ${await page.locator('#game-state').textContent()} after ${Date.now() - drivingFrom} ms of driving`);
    await shot(page, 'drive');

    // Leaving the page ends the session: the agent's episode reaches the Store.
    await page.getByRole('link', { name: 'Episodes' }).click();
    await page.locator('tr[data-robot="rover-0"]').first().waitFor({ timeout: 40000 });
    const id = await page.locator('tr[data-robot="rover-0"]').first().getAttribute('data-episode');
    await page.locator(`tr[data-episode="${id}"] [data-status="complete"]`).waitFor({ timeout: 40000 });
    await shot(page, 'episodes');
    await page.goto(`${stack.url}/#/episodes/${id}`);
    await page.getByRole('heading', { name: `Episode ${id}` }).waitFor();
    // Its raw GPS track drawn on the map (the tracks are on the map's canvas; the detail names them).
    const detail = page.getByRole('region', { name: 'Episode detail' });
    await detail.filter({ hasText: /gps \([1-9]\d+ points\)/ }).waitFor();
    // Its quality plots once the worker's smoother has run (reloaded until then, 60 s at most).
    const plotsFrom = Date.now();
    for (;;) {
      const plots = page.getByRole('region', { name: 'Quality plots' });
      await plots.waitFor();
      await page.waitForFunction(() => {
        const r = document.querySelector('[aria-label="Quality plots"]');
        return r && (r.querySelector('canvas') || r.textContent.includes('Quality plots:'));
      });
      if (await plots.locator('canvas').count() >= 3) break;
      assert.ok(Date.now() - plotsFrom < 60000, `quality plots within 60 s: ${await plots.textContent()}`);
      await page.waitForTimeout(2000);
      await page.reload();
    }
    await shot(page, 'episode');
    await page.locator('#episode-map canvas').waitFor();
    await page.context().close();
  });

  test('an operator\'s E-stop stops a moving rover within 1 s', async () => {
    const gamer = await signedIn('gus');
    await gamer.goto(`${stack.url}/#/drive/rover-2`);
    await gamer.getByRole('status').filter({ hasText: 'You are driving rover-2' }).waitFor();
    const operator = await signedIn('olga');
    await operator.goto(`${stack.url}/#/robot/rover-2`);
    await operator.getByRole('button', { name: 'E-stop', exact: true }).waitFor();
    await gamer.keyboard.down('ArrowUp');
    try {
      await waitFor('rover-2 to move', async () => (await stack.truth(2)).v_mps > 0.2, 8000, 50);
      const t0 = Date.now();
      await operator.getByRole('button', { name: 'E-stop', exact: true }).click();
      const cmdMs = await msUntil(2, commandStopped, t0);
      const restMs = await msUntil(2, atRest, t0);
      console.log(`e-stop: 0/0 at rover-2 ${cmdMs} ms after the click, at rest after ${restMs} ms`);
      // The fleet's part (click -> fleetd -> DDS -> agent -> SDK) within 1 s; the simulated
      // rover then brakes from about 1 m/s (its motors' lag), at rest about a second later.
      assert.ok(cmdMs < 1000, `0/0 at rover-2 ${cmdMs} ms after the e-stop`);
      assert.ok(restMs < 2500, `rover-2 at rest ${restMs} ms after the e-stop`);
      await operator.getByRole('status').filter({ hasText: 'E-stop engaged' }).waitFor();
      await shot(operator, 'estop');
    } finally {
      await gamer.keyboard.up('ArrowUp');
    }
    await operator.getByRole('button', { name: 'Clear e-stop' }).click();
    await operator.getByRole('status').filter({ hasText: 'E-stop cleared' }).waitFor();
    await gamer.context().close();
    await operator.context().close();
  });

  test('an operator dispatches a two-waypoint mission by clicking the map and sees it complete', async () => {
    const page = await signedIn('olga');
    await page.getByRole('link', { name: 'Missions' }).click();
    await page.locator('#mission-map .leaflet-image-layer').waitFor();
    await page.getByLabel('Rover', { exact: true }).selectOption('rover-1');
    const wps = stack.route(1, 10, 2);
    // Zoom the map onto the route, then click each waypoint's spot.
    await page.evaluate((w) => window.erzMaps.missions.fitBounds(w.map((p) => [p.lat, p.lon]),
      { padding: [80, 80], maxZoom: 21, animate: false }), wps);
    const box = await page.locator('#mission-map').boundingBox();
    for (const w of wps) {
      const p = await page.evaluate((w) => window.erzMaps.missions.latLngToContainerPoint([w.lat, w.lon]), w);
      await page.mouse.click(box.x + p.x, box.y + p.y);
    }
    await waitFor('two waypoints listed', async () =>
      (await page.getByRole('list', { name: 'Waypoints' }).locator('li').count()) === 2);
    await page.getByRole('button', { name: 'Dispatch' }).click();
    const status = await page.getByRole('status').filter({ hasText: /dispatched|failed/ });
    await status.waitFor();
    const text = await status.textContent();
    assert.match(text, /Mission (\S+) dispatched to rover-1/, text);
    const id = text.match(/Mission (\S+) dispatched/)[1];
    await page.locator(`tr[data-mission="${id}"] [data-mission-state="underway"], tr[data-mission="${id}"] [data-mission-state="completed"]`)
      .first().waitFor({ timeout: 20000 });
    await shot(page, 'mission-underway');
    await page.locator(`tr[data-mission="${id}"] [data-mission-state]`).filter({ hasText: /completed|failed|canceled/ })
      .waitFor({ timeout: 90000 });
    assert.equal(await page.locator(`tr[data-mission="${id}"] [data-mission-state]`).textContent(), 'completed');
    await shot(page, 'mission');
    await page.context().close();
  });

  test('a gamer cannot dispatch, and sees Drive', async () => {
    const page = await signedIn('gus');
    await page.getByRole('link', { name: 'Drive rover-0' }).waitFor();
    await page.getByRole('link', { name: 'Missions' }).click();
    await page.getByText('Missions are dispatched by operators.').waitFor();
    assert.equal(await page.getByRole('button', { name: 'Dispatch' }).count(), 0);
    assert.equal(await page.getByRole('link', { name: 'Admin' }).count(), 0);
    await page.goto(`${stack.url}/#/robot/rover-0`);
    await page.getByRole('link', { name: 'Drive' }).first().waitFor();
    assert.equal(await page.getByRole('button', { name: 'E-stop', exact: true }).count(), 0);
    await page.context().close();
  });

  test('an admin sees the users and the audit log, makes and revokes a token; the models page answers', async () => {
    const page = await signedIn('ann');
    await page.getByRole('link', { name: 'Admin' }).click();
    await page.getByRole('table', { name: 'Users' }).getByRole('cell', { name: 'olga', exact: true }).waitFor();
    await page.getByRole('table', { name: 'Audit log' }).getByRole('cell', { name: 'mission.dispatch' }).first().waitFor();
    // A script's token: made here (shown once), it works with its role, then revoked here.
    await page.getByLabel('Token name').fill('nightly-eval');
    await page.getByLabel('Token role').selectOption('viewer');
    await page.getByRole('button', { name: 'Create token' }).click();
    const made = page.locator('#token-made').filter({ hasText: /shown once/ });
    await made.waitFor();
    const [, id, token] = (await made.textContent()).match(/Token ([0-9a-f]{12}) .*: ([0-9a-f]{64})/);
    const me = async () => (await fetch(`${stack.url}/api/v1/me`, { headers: { Authorization: `Bearer ${token}` } })).status;
    assert.equal(await me(), 200);
    await page.locator(`tr[data-token="${id}"]`).waitFor();
    await shot(page, 'admin');
    await page.getByRole('button', { name: `Revoke ${id}` }).click();
    await page.locator(`tr[data-token="${id}"]`).waitFor({ state: 'detached' });
    assert.equal(await me(), 401, 'the revoked token no longer works');
    await page.getByRole('table', { name: 'Audit log' }).getByRole('cell', { name: 'token.revoke' }).first().waitFor();
    await page.getByRole('link', { name: 'Models' }).click();
    await page.getByRole('region', { name: 'Aliases' }).getByRole('table').waitFor();
    await shot(page, 'models');
    await page.context().close();
  });

  test('models: a version, an operator rolls its alias out with the slider, an evaluation report with its plot', async () => {
    // A LogoNav version in the registry (fleetctl, as an operator ships one) behind "stable" at 10 %.
    const fleetctl = (...args) => execFileSync(join(stack.bin, 'fleetctl'), args, { env: stack.env, encoding: 'utf8' });
    const models = join(stack.dir, 'models');
    const version = JSON.parse(fleetctl('--data', models, 'models', 'init', 'logonav', '--json', '--seed', '1')).model;
    const reg = ['--registry', stack.registryUrl, '--token-file', join(stack.dir, 'registry-token')];
    fleetctl('--data', models, 'registry', 'push', version, ...reg);
    fleetctl('registry', 'alias', 'set', 'stable', version, '--percent', '10', ...reg);
    // An evaluation run as fleetctl eval leaves it in the data dir: its report and a plot.
    const run = join(stack.data, 'eval', 'run-web');
    mkdirSync(join(run, 'plots'), { recursive: true });
    writeFileSync(join(run, 'report.json'), JSON.stringify({
      policies: { mbra: { goal_success: 0.8, coverage: 0.9 }, gps: { goal_success: 0.5, coverage: 0.7 } }, trials: [] }));
    copyFileSync(join(repo, 'web', 'docs', 'fleet.png'), join(run, 'plots', 't0.mbra.png'));

    const page = await signedIn('olga');
    await page.getByRole('link', { name: 'Models' }).click();
    await page.getByRole('region', { name: 'Models' }).getByRole('cell', { name: version }).waitFor();
    await page.getByRole('slider', { name: 'Rollout of stable (%)' }).fill('50');
    await page.getByRole('button', { name: 'Save rollout of stable' }).click();
    await page.getByRole('status').filter({ hasText: `stable: ${version} at 50 %` }).waitFor();
    const aliases = await stack.api('GET', '/api/v1/aliases', await stack.login('olga'));
    assert.equal(aliases.aliases.find((a) => a.alias === 'stable' || a.name === 'stable').rollout_percent, 50,
      'the registry holds the new rollout');
    await page.getByRole('table', { name: 'Results of run-web' }).getByRole('cell', { name: 'mbra' }).waitFor();
    await page.getByRole('img', { name: 'run-web t0.mbra.png' }).waitFor();
    await shot(page, 'models-rollout');
    await page.context().close();
    // A viewer sees the rollout but no slider.
    const viewer = await signedIn('vic');
    await viewer.getByRole('link', { name: 'Models' }).click();
    await viewer.getByRole('region', { name: 'Aliases' }).getByRole('cell', { name: '50 %' }).waitFor();
    assert.equal(await viewer.getByRole('slider').count(), 0);
    await viewer.context().close();
  });

  test('a lost API connection shows a visible notice', async () => {
    const page = await signedIn('olga');
    await page.locator('tr[data-robot="rover-0"]').waitFor();
    assert.equal(await page.getByRole('alert').filter({ hasText: 'Connection to the fleet lost' }).count(), 0);
    await stack.fleetd.stop('SIGKILL');
    await page.getByRole('alert').filter({ hasText: 'Connection to the fleet lost' }).waitFor({ timeout: 5000 });
    await shot(page, 'connection-lost');
    await page.context().close();
  });
});
