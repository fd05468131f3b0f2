// Robot: the live front camera, telemetry with small live plots, and Drive / E-stop /
// Clear e-stop (the buttons the user's role allows).
import { may, message, post } from '../api';
import { ago, fill, fmt, h } from '../dom';
import { feed, type Robot } from '../feed';
import { cameraView } from '../camera';
import { LivePlot } from '../plot';
import { stateName } from '../map';

const kFixRank: Record<string, number> = { none: 0, gps: 1, dgps: 2, rtk_float: 3, rtk_fixed: 4 };

export function robotPage(root: HTMLElement, id: string): () => void {
  const cam = cameraView(id);
  const info = h('dl', { class: 'telemetry', 'aria-label': 'Telemetry' });
  const status = h('p', { role: 'status', class: 'status' });
  const buttons = h('div', { class: 'buttons' },
    may('gamer') && h('a', { class: 'button', href: `#/drive/${encodeURIComponent(id)}` }, 'Drive'),
    may('operator') && h('button', { type: 'button', class: 'danger', onclick: () => estop(false) }, 'E-stop'),
    may('operator') && h('button', { type: 'button', onclick: () => estop(true) }, 'Clear e-stop'));
  const plots = h('div', { class: 'plots' });
  root.append(h('h1', {}, `Robot ${id}`), buttons, status,
    h('div', { class: 'split' }, cam.el, h('div', { class: 'side' }, info, plots)));
  const speed = new LivePlot(plots.appendChild(h('div')), 'speed (m/s)', ['speed'], 1.5);
  // What the rover was told (the latest command the SDK accepted) against what it did (speed).
  const command = new LivePlot(plots.appendChild(h('div')), 'command (normalized, -1..1)', ['linear', 'angular'], 1);
  const latency = new LivePlot(plots.appendChild(h('div')), 'teleop command → applied (s)', ['latency'], 0.05);
  const fix = new LivePlot(plots.appendChild(h('div')), 'GPS fix (0 none … 4 RTK fixed)', ['fix'], 4);

  async function estop(clear: boolean) {
    status.textContent = clear ? 'clearing the e-stop…' : 'e-stop sent…';
    try {
      await post(`/api/v1/robots/${encodeURIComponent(id)}/estop${clear ? '/clear' : ''}`);
      status.textContent = clear ? 'E-stop cleared' : 'E-stop engaged: the robot holds until it is cleared';
    } catch (e) {
      status.textContent = `${clear ? 'Clear e-stop' : 'E-stop'} failed: ${message(e)}`;
    }
  }
  const show = (robots: Robot[]) => {
    const r = robots.find((x) => x.id === id);
    if (!r) { fill(info, h('dd', {}, 'no such robot (yet)')); return; }
    const s = r.state;
    const row = (k: string, v: string) => [h('dt', {}, k), h('dd', {}, v)];
    fill(info, ...[
      row('State', stateName(r)), row('Last seen', ago(r.last_seen_unix_s)),
      row('Position', s && s.lat !== null ? `${s.lat.toFixed(6)}, ${s.lon!.toFixed(6)}` : '–'),
      row('Fix', s?.fix ?? '–'), row('Speed', `${fmt(s?.speed_mps, 2)} m/s`),
      row('Battery', `${fmt(s?.battery_pct, 0)} %`), row('Model', s?.model_version || '–'),
      row('Mission', s?.mission_id || '–'), row('Driver', r.teleop_driver ?? '–'),
      row('Issues', s?.issues?.join(', ') || 'none'),
    ].flat());
    if (s) {
      speed.push(s.t_unix_s, [s.speed_mps]);
      command.push(s.t_unix_s, [s.command?.linear ?? null, s.command?.angular ?? null]);
      latency.push(s.t_unix_s, [s.teleop_latency_s]);
      fix.push(s.t_unix_s, [kFixRank[s.fix] ?? null]);
    }
  };
  show(feed.lastRobots);
  const off = [feed.subscribe(['robots']), feed.on('robots', (m) => show(m.robots))];
  return () => { off.forEach((f) => f()); cam.stop(); speed.destroy(); command.destroy(); latency.destroy(); fix.destroy(); };
}
