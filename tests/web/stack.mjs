// A real fleet on loopback for the browser tests: erz-sim (N rovers, no scripted gamers, OS-
// picked ports), an edge agent per rover, ingest, worker, registry and fleetd serving the built
// web app, on one temp data dir, with DDS on loopback under this run's own discovery Tag.
// Programs come from ERZ_BIN_DIR (ctest passes the build's bin/); the web app from ERZ_WEB_DIR
// (default: the bin dir's ../web, built there by scripts/build).
import { spawn, execFileSync } from 'node:child_process';
import { createWriteStream, existsSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

export const repo = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
export const password = 'a long enough password';

// Waits until `f()` answers a truthy value (polled every `everyMs`); throws after `timeoutMs`
// with `what` and the last error or value.
export async function waitFor(what, f, timeoutMs = 10000, everyMs = 100) {
  const deadline = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try {
      const v = await f();
      if (v) return v;
      last = v;
    } catch (e) { last = e; }
    if (Date.now() > deadline) throw new Error(`timed out after ${timeoutMs} ms waiting for ${what} (last: ${last?.stack ?? JSON.stringify(last)})`);
    await new Promise((r) => setTimeout(r, everyMs));
  }
}

class Child {
  constructor(name, argv, env, logPath) {
    this.name = name;
    this.out = '';
    this.exited = null;
    const log = createWriteStream(logPath);
    this.proc = spawn(argv[0], argv.slice(1), { env, stdio: ['ignore', 'pipe', 'pipe'] });
    const take = (b) => { this.out += b.toString(); log.write(b); };
    this.proc.stdout.on('data', take);
    this.proc.stderr.on('data', take);
    this.done = new Promise((r) => this.proc.on('exit', (code, signal) => { this.exited = { code, signal }; log.end(); r(); }));
  }
  // The first stdout/stderr line matching `re` (its match), within `timeoutMs`.
  async line(re, timeoutMs = 30000) {
    return waitFor(`${this.name}: ${re}`, () => {
      if (this.exited) throw new Error(`${this.name} exited ${JSON.stringify(this.exited)}:\n${this.out}`);
      return this.out.match(re);
    }, timeoutMs, 50);
  }
  async stop(signal = 'SIGTERM', timeoutMs = 10000) {
    if (this.exited) return this.exited;
    this.proc.kill(signal);
    const t = setTimeout(() => this.proc.kill('SIGKILL'), timeoutMs);
    await this.done;
    clearTimeout(t);
    return this.exited;
  }
}

export class Stack {
  constructor({ rovers = 3, seed = 4, frontSize = '320x180', cameraFps = 5 } = {}) {
    this.rovers = rovers;
    this.seed = seed;
    this.frontSize = frontSize;
    this.cameraFps = cameraFps;
    this.bin = resolve(process.env.ERZ_BIN_DIR ?? join(repo, 'build', 'bin'));
    this.web = resolve(process.env.ERZ_WEB_DIR ?? join(this.bin, '..', 'web'));
    this.dir = mkdtempSync(join(tmpdir(), 'erz-web-test-'));
    this.tag = `erz-web-${process.pid}-${Math.floor(Math.random() * 1e6)}`;
    this.children = [];
    this.env = { ...process.env, ERZ_DDS_TAG: this.tag };
    delete this.env.CYCLONEDDS_URI;
  }

  start(name, args) {
    const c = new Child(name, [join(this.bin, name.split('#')[0]), ...args], this.env, join(this.dir, `${name.replace('#', '-')}.log`));
    this.children.push(c);
    return c;
  }

  async up() {
    if (!existsSync(join(this.web, 'index.html'))) {
      // Not built by scripts/build: build it here (needs web/node_modules).
      execFileSync('node', [join(repo, 'web', 'build.mjs'), this.web], { stdio: 'inherit' });
    }
    const data = join(this.dir, 'data');
    const dds = ['--dds-config', join(repo, 'deploy', 'dds', 'loopback.xml')];
    writeFileSync(join(this.dir, 'pw'), `${password}\n`);
    writeFileSync(join(this.dir, 'registry-token'), 'web-test-registry-token-0123456789', { mode: 0o600 });
    for (const [name, role] of [['olga', 'operator'], ['gus', 'gamer'], ['ida', 'gamer'], ['ann', 'admin'], ['vic', 'viewer']]) {
      execFileSync(join(this.bin, 'fleetctl'), ['--data', data, 'users', 'add', name, '--role', role,
        '--password-file', join(this.dir, 'pw')], { env: this.env, stdio: 'pipe' });
    }
    const sim = this.start('erz-sim', ['--rovers', String(this.rovers), '--http-port-base', '0', '--seed', String(this.seed),
      '--front-size', this.frontSize, '--camera-fps', String(this.cameraFps), '--log-level', 'warn']);
    this.start('ingest', ['--data', data, ...dds, '--log-level', 'warn']);
    this.start('worker', ['--data', data, '--concurrency', '1']);
    const registry = this.start('registry', ['--data', join(this.dir, 'registry'), '--port', '0',
      '--token-file', join(this.dir, 'registry-token'), ...dds]);
    await sim.line(/erz-sim ready/);
    this.simUrl = `http://127.0.0.1:${sim.out.match(/^sim http:\/\/127\.0\.0\.1:(\d+)/m)[1]}`;
    this.roverUrls = [];
    for (let i = 0; i < this.rovers; i++) {
      this.roverUrls.push(`http://127.0.0.1:${sim.out.match(new RegExp(`^rover-${i} http://127\\.0\\.0\\.1:(\\d+)`, 'm'))[1]}`);
    }
    const agents = this.roverUrls.map((url, i) => this.start(`edge-agent#${i}`, ['--robot-id', `rover-${i}`, '--sdk-url', url,
      '--spool', join(this.dir, `spool-${i}`), ...dds, '--max-command', '1.0', '--subgoal-switch-m', '3', '--log-level', 'info']));
    const registryPort = (await registry.line(/registry ready on port (\d+)/))[1];
    this.registryUrl = `http://127.0.0.1:${registryPort}`;
    this.data = data;
    this.fleetd = this.start('fleetd', ['--data', data, '--port', '0', ...dds, '--web', this.web, '--sim', this.simUrl,
      '--registry', `http://127.0.0.1:${registryPort}`, '--registry-token-file', join(this.dir, 'registry-token'),
      '--log-level', 'info']);
    for (const a of agents) await a.line(/edge-agent ready/);
    this.url = `http://127.0.0.1:${(await this.fleetd.line(/fleetd ready on port (\d+)/))[1]}`;
    // Every rover heard by fleetd before a test uses it.
    const token = await this.login('olga');
    await waitFor('every rover online in fleetd', async () => {
      const robots = await this.api('GET', '/api/v1/robots', token);
      return robots.filter((r) => r.online).length === this.rovers;
    }, 30000, 200);
  }

  async down() {
    // Agents first (they end their episodes), then the rest.
    const agents = this.children.filter((c) => c.name.startsWith('edge-agent'));
    await Promise.all(agents.map((c) => c.stop()));
    await Promise.all(this.children.filter((c) => !agents.includes(c)).map((c) => c.stop()));
    if (!process.env.ERZ_WEB_KEEP) rmSync(this.dir, { recursive: true, force: true });
  }

  logs() {
    return this.children.map((c) => `--- ${c.name}\n${c.out.slice(-3000)}`).join('\n');
  }

  async api(method, path, token, body) {
    const r = await fetch(this.url + path, {
      method, headers: { ...(token ? { Authorization: `Bearer ${token}` } : {}), 'Content-Type': 'application/json' },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    const text = await r.text();
    if (!r.ok) throw new Error(`${method} ${path}: ${r.status} ${text}`);
    return text ? JSON.parse(text) : null;
  }
  // A new browser context signed in as `user` on the dashboard, on its Fleet page.
  async signedIn(browser, user) {
    const page = await (await browser.newContext({ viewport: { width: 1280, height: 800 } })).newPage();
    page.on('pageerror', (e) => console.error(`[${user} page error] ${e.stack ?? e}`));
    await page.goto(`${this.url}/#/login`);
    await page.getByLabel('Username').fill(user);
    await page.getByLabel('Password').fill(password);
    await page.getByRole('button', { name: 'Sign in' }).click();
    await page.getByRole('heading', { name: 'Fleet' }).waitFor();
    return page;
  }

  async login(user) {
    return (await this.api('POST', '/api/v1/login', null, { username: user, password })).token;
  }
  // The simulator's ground truth of rover i (evaluation only: the web app never reads it).
  async truth(i) {
    return (await fetch(`${this.simUrl}/sim/truth?rover=${i}`)).json();
  }
  // Waypoints along a drivable route of rover i (erz-sim route), as {lat, lon}.
  route(i, lengthM, waypoints) {
    const out = execFileSync(join(this.bin, 'erz-sim'), ['route', '--seed', String(this.seed), '--rover', String(i),
      '--length', String(lengthM), '--waypoints', String(waypoints)], { env: this.env }).toString();
    return JSON.parse(out).waypoints.map((w) => ({ lat: w.lat, lon: w.lon }));
  }
}
