// Drive (the game): the live camera large, a minimap, keyboard/gamepad teleop, a HUD (speed,
// round-trip time, command -> applied latency, game checkpoints with distance and bearing,
// time and score), the "Checkpoint reached" button and the leaderboard. When the rover is
// driven by someone else, the queue position, tried again every 2 s.
import { ApiError, get, message, post, request, session } from '../api';
import { fill, fmt, h, table } from '../dom';
import { feed, type Robot } from '../feed';
import { cameraView } from '../camera';
import { compassDeg, fleetMap, L, RoverLayer } from '../map';
import { bearingDeg, distanceM } from '../geo';
import { teleopLoop } from '../teleop';

interface Checkpoint { seq: number; lat: number; lon: number; reached: boolean }
interface Game {
  id: string; robot: string; player: string; state: string; checkpoints: Checkpoint[];
  total: number; reached: number; duration_s: number; score: number; message: string; rank?: number;
}

export function drivePage(root: HTMLElement, id: string): () => void {
  const cam = cameraView(id, 'camera-large');
  const status = h('p', { role: 'status', class: 'status', id: 'drive-status' }, 'Taking the rover…');
  const hud = h('dl', { class: 'hud', 'aria-label': 'HUD' });
  const gameEl = h('section', { 'aria-label': 'Game' });
  const boardEl = h('section', { 'aria-label': 'Leaderboard' });
  const miniEl = h('div', { class: 'minimap', role: 'region', 'aria-label': 'Minimap' });
  const startBtn = h('button', { type: 'button', onclick: () => startGame() }, 'Start game');
  const claimBtn = h('button', { type: 'button', onclick: () => checkpoint(), disabled: true }, 'Checkpoint reached');
  const endBtn = h('button', { type: 'button', onclick: () => endGame(), disabled: true }, 'End game');
  root.append(h('h1', {}, `Drive ${id}`), status,
    h('div', { class: 'drive' },
      h('div', {}, cam.el, h('div', { class: 'below' }, gameEl, boardEl)),
      h('div', {}, miniEl, hud, h('div', { class: 'buttons' }, startBtn, claimBtn, endBtn))),
    h('p', { class: 'help' }, 'W/↑ forward, S/↓ back, A/← left, D/→ right, or a gamepad\'s left stick. ',
      'Releasing the keys, leaving the window or hiding the tab stops the rover.'));

  let sessionId: string | null = null;
  let closed = false;
  let retry: number | undefined;
  let began = 0;
  let robot: Robot | undefined;
  let game: Game | null = null;
  let sent = { linear: 0, angular: 0, n: 0 };
  let layer: RoverLayer | null = null;
  let cpLayer: L.LayerGroup | null = null;
  let minimap: L.Map | null = null;
  fleetMap(miniEl, 'drive', { zoomControl: false }).then((map) => {
    minimap = map;
    layer = new RoverLayer(map);
    cpLayer = L.layerGroup().addTo(map);
    showRobots(feed.lastRobots);
    drawCheckpoints();
  });

  async function take() {
    if (closed) return;
    try {
      const s = await post('/api/v1/teleop/sessions', { robot: id });
      if (closed) { request('DELETE', `/api/v1/teleop/sessions/${s.id}`).catch(() => undefined); return; }
      sessionId = s.id;
      began = Date.now();
      status.textContent = `You are driving ${id} (session ${s.id}). Hold W or ↑ to drive.`;
      startBtn.disabled = !!game && (game.state === 'playing' || game.state === 'starting');
    } catch (e) {
      if (e instanceof ApiError && e.status === 409 && e.body?.queue_position !== undefined) {
        status.textContent = `${id} is driven by ${e.body.driver || 'someone else'}: ` +
          `you are number ${e.body.queue_position} in the queue.`;
      } else {
        status.textContent = `Cannot drive ${id}: ${message(e)}. Trying again…`;
      }
      retry = window.setTimeout(take, 2000);
    }
  }
  const loop = teleopLoop(() => sessionId, (linear, angular) => { sent = { linear, angular, n: sent.n + 1 }; });

  function showRobots(robots: Robot[]) {
    robot = robots.find((r) => r.id === id);
    if (robot) layer?.update([robot]);
    // The minimap follows the rover, close in.
    const at = layer?.position(id);
    if (minimap && at) minimap.setView(at, Math.max(minimap.getZoom(), 18.5), { animate: false });
    renderHud();
    renderGame();
  }
  function renderHud() {
    const s = robot?.state;
    const row = (k: string, v: string) => [h('dt', {}, k), h('dd', { 'data-hud': k }, v)];
    fill(hud, ...[
      row('Speed', `${fmt(s?.speed_mps, 2)} m/s`),
      row('Command', `${fmt(sent.linear, 2)} / ${fmt(sent.angular, 2)}`),
      row('Round trip', feed.rttMs === null ? '–' : `${feed.rttMs.toFixed(0)} ms`),
      row('Command → applied', s?.teleop_latency_s ? `${(s.teleop_latency_s * 1000).toFixed(0)} ms` : '–'),
      row('Time', began ? `${((Date.now() - began) / 1000).toFixed(0)} s` : '–'),
      row('Score', game ? fmt(game.score, 0) : '–'),
    ].flat());
  }
  function renderGame() {
    if (!game) { fill(gameEl, h('h2', {}, 'Game'), h('p', {}, 'No game running: press "Start game".')); return; }
    const s = robot?.state;
    const here = s && s.lat !== null && s.lon !== null ? [s.lat, s.lon!] : null;
    const heading = s?.heading_rad === null || s?.heading_rad === undefined ? null : compassDeg(s.heading_rad);
    const distance = (c: Checkpoint) => here ? distanceM(here[0], here[1], c.lat, c.lon) : null;
    const bearing = (c: Checkpoint) => here ? bearingDeg(here[0], here[1], c.lat, c.lon) : null;
    // How far to turn to face the checkpoint: + right, - left, in (-180, 180].
    const turn = (c: Checkpoint) => {
      const b = bearing(c);
      return b === null || heading === null ? null : 180 - ((540 - (b - heading)) % 360 + 360) % 360;
    };
    fill(gameEl, h('h2', {}, 'Game'),
      h('p', { id: 'game-state', 'aria-live': 'polite' },
        `${game.state}: ${game.reached} of ${game.total} checkpoints, score ${fmt(game.score, 0)}`,
        game.message ? ` — ${game.message}` : ''),
      table<Checkpoint>('Checkpoints', [
        ['#', (c) => c.seq],
        ['Distance', (c) => `${fmt(distance(c))} m`],
        ['Bearing', (c) => `${fmt(bearing(c), 0)}°`],
        ['Turn', (c) => { const t = turn(c); return t === null ? '–' : `${Math.abs(t).toFixed(0)}° ${t >= 0 ? 'right' : 'left'}`; }],
        ['Reached', (c) => c.reached ? 'yes' : 'no'],
      ], game.checkpoints ?? [], (c) => ({
        'data-seq': c.seq, 'data-reached': c.reached, 'data-distance-m': distance(c)?.toFixed(2), 'data-turn-deg': turn(c)?.toFixed(1),
      })));
    const playing = game.state === 'playing' || game.state === 'starting';
    startBtn.disabled = playing || !sessionId;
    claimBtn.disabled = !playing;
    endBtn.disabled = !playing;
    renderHud();
  }
  function drawCheckpoints() {
    if (!cpLayer) return;
    cpLayer.clearLayers();
    for (const c of game?.checkpoints ?? []) {
      L.circle([c.lat, c.lon], { radius: 15, color: c.reached ? '#1a3' : '#d72', weight: 2 })
        .bindTooltip(`checkpoint ${c.seq}`).addTo(cpLayer);
    }
  }
  function setGame(g: Game) {
    game = g;
    renderGame();
    drawCheckpoints();
    if (['won', 'ended', 'failed'].includes(g.state)) loadBoard();
  }
  async function startGame() {
    try {
      setGame(await post('/api/v1/games', { robot: id }));
    } catch (e) { status.textContent = `The game did not start: ${message(e)}`; }
  }
  // The agent claims a checkpoint with the SDK when the rover's GPS is within reach; the button
  // asks for the game's latest state and shows the SDK's answer.
  // The player's claim: the agent asks the SDK now and its 15 m rule decides; the answer comes
  // with the game's next status (up to a few seconds), which is then shown.
  async function checkpoint() {
    if (!game) return;
    const g0 = game;
    try {
      await post(`/api/v1/games/${g0.id}/claim`);
      status.textContent = 'Checkpoint: claim sent, the SDK decides…';
      const until = Date.now() + 5000;
      let g: Game = await get(`/api/v1/games/${g0.id}`);
      while (Date.now() < until && g.message === g0.message && g.reached === g0.reached) {
        await new Promise((r) => setTimeout(r, 250));
        g = await get(`/api/v1/games/${g0.id}`);
      }
      setGame(g);
      status.textContent = `Checkpoint: ${g.message || `${g.reached} of ${g.total} reached`}` +
        ` (score ${fmt(g.score, 0)})`;
    } catch (e) { status.textContent = `Checkpoint: ${message(e)}`; }
  }
  async function endGame() {
    if (!game) return;
    try { await post(`/api/v1/games/${game.id}/end`); } catch (e) { status.textContent = message(e); }
  }
  async function loadBoard() {
    try {
      const board: Game[] = await get('/api/v1/games/leaderboard?limit=10');
      fill(boardEl, table<Game>('Leaderboard', [
        ['Rank', (g) => g.rank ?? ''], ['Player', (g) => g.player], ['Score', (g) => fmt(g.score, 0)],
        ['Checkpoints', (g) => `${g.reached}/${g.total}`], ['Time', (g) => `${fmt(g.duration_s, 0)} s`],
      ], board));
    } catch (e) { fill(boardEl, h('p', {}, `Leaderboard: ${message(e)}`)); }
  }

  const off = [
    feed.subscribe(['robots', 'games']),
    feed.on('robots', (m) => showRobots(m.robots)),
    feed.on('game', (m) => { if (m.game.robot === id && (!game || m.game.id === game.id)) setGame(m.game); }),
    feed.on('error', (m) => {
      if (m.session && m.session === sessionId) {
        sessionId = null;
        status.textContent = `Your session ended: ${m.detail}. Taking the rover again…`;
        retry = window.setTimeout(take, 2000);
      }
    }),
  ];
  const pinger = window.setInterval(() => { feed.ping(); renderHud(); }, 1000);
  const me = session()!.name;
  (async () => {  // a game of mine already running here goes on
    try {
      const games: Game[] = await get('/api/v1/games?limit=20');
      const mine = games.find((g) => g.robot === id && g.player === me && (g.state === 'playing' || g.state === 'starting'));
      if (mine && !game) setGame(mine);
    } catch { /* the list is a convenience */ }
  })();
  startBtn.disabled = true;
  renderGame();
  loadBoard();
  take();
  return () => {
    closed = true;
    loop.stop();
    window.clearTimeout(retry);
    window.clearInterval(pinger);
    off.forEach((f) => f());
    cam.stop();
    if (sessionId) request('DELETE', `/api/v1/teleop/sessions/${sessionId}`).catch(() => undefined);
  };
}
