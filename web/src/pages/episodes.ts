// Episodes: the recorded episodes with their pipeline stages' states, one episode's raw GPS
// and smoothed track on the map with its quality figures and plots (the smoother's own estimates
// over time: speed, position 1-sigma, compass bias), and the jobs with their states.
import { get, message } from '../api';
import { fill, fmt, h, table, time } from '../dom';
import { fleetMap, L } from '../map';
import { seriesPlot } from '../plot';

interface Episode {
  id: string; robot_id: string; source: string; status: string; started_unix_s: number;
  duration_s: number; n_samples: number; n_frames: number; distance_m: number;
  stages?: Record<string, { state: string }>; meta?: any;
}
interface Job { id: string; kind: string; state: string; attempts: number; episode: string; worker: string; error: string }

export function episodesPage(root: HTMLElement, selected: string): () => void {
  const listEl = h('section', { 'aria-label': 'Episodes' }, h('p', {}, 'loading…'));
  const jobsEl = h('section', { 'aria-label': 'Jobs' });
  const mapEl = h('div', { class: 'map', id: 'episode-map', role: 'region', 'aria-label': 'Episode track' });
  const detailEl = h('section', { 'aria-label': 'Episode detail' },
    h('p', { class: 'help' }, 'Choose an episode below to see its track: raw GPS dashed, smoothed solid.'));
  root.append(h('h1', {}, 'Episodes'),
    h('div', { class: 'split' }, mapEl, h('div', { class: 'side' }, detailEl)), listEl, jobsEl);
  let map: L.Map | null = null;
  let track: L.GeoJSON | null = null;
  const ready = fleetMap(mapEl, 'episodes').then((m) => (map = m));
  const details = new Map<string, Episode>();

  async function load() {
    try {
      const eps: Episode[] = await get('/api/v1/episodes?limit=100');
      // Per-stage states come with each episode's own record (the first 30).
      await Promise.all(eps.slice(0, 30).map(async (e) => {
        try { details.set(e.id, await get(`/api/v1/episodes/${encodeURIComponent(e.id)}`)); } catch { /* listed without */ }
      }));
      const stages = (e: Episode) => Object.entries(details.get(e.id)?.stages ?? {})
        .map(([k, v]) => `${k}: ${v.state}`).join(', ') || '–';
      fill(listEl, table<Episode>(`${eps.length} episodes`, [
        ['Episode', (e) => h('a', { href: `#/episodes/${encodeURIComponent(e.id)}` }, e.id)],
        ['Robot', (e) => e.robot_id], ['Source', (e) => e.source],
        ['Status', (e) => h('span', { 'data-status': e.status }, e.status)],
        ['Started', (e) => time(e.started_unix_s)], ['Duration', (e) => `${fmt(e.duration_s, 0)} s`],
        ['Distance', (e) => `${fmt(e.distance_m)} m`], ['Stages', stages],
      ], eps, (e) => ({ 'data-episode': e.id, 'data-robot': e.robot_id })));
      const jobs: Job[] = await get('/api/v1/jobs?limit=100');
      fill(jobsEl, table<Job>(`${jobs.length} jobs`, [
        ['Job', (j) => j.id], ['Kind', (j) => j.kind], ['Episode', (j) => j.episode],
        ['State', (j) => j.state], ['Attempts', (j) => j.attempts], ['Error', (j) => j.error || ''],
      ], jobs));
    } catch (e) { fill(listEl, h('p', {}, `Episodes: ${message(e)}`)); }
  }
  async function show(id: string) {
    try {
      const [ep, geo] = await Promise.all([get(`/api/v1/episodes/${encodeURIComponent(id)}`),
        get(`/api/v1/episodes/${encodeURIComponent(id)}/track`)]);
      await ready;
      track?.remove();
      track = L.geoJSON(geo, {
        style: (f) => f?.properties?.kind === 'gps'
          ? { color: '#d72', weight: 2, dashArray: '3 3' } : { color: '#27d', weight: 3 },
      }).addTo(map!);
      if (track.getBounds().isValid()) map!.fitBounds(track.getBounds(), { maxZoom: 20 });
      const quality = ep.meta?.quality ?? ep.meta?.filter ?? null;
      fill(detailEl, h('h2', {}, `Episode ${id}`),
        table<[string, { state: string }]>('Pipeline stages', [['Stage', ([k]) => k], ['State', ([, v]) => v.state]],
          Object.entries(ep.stages ?? {})),
        h('p', {}, `${ep.robot_id}, ${ep.source}, ${fmt(ep.duration_s, 0)} s, ${ep.n_samples} samples, ` +
          `${ep.n_frames} frames, ${fmt(ep.distance_m)} m; tracks: ` +
          (geo.features ?? []).map((f: any) => `${f.properties?.kind} (${f.properties?.points} points)`).join(', ')),
        quality && h('pre', { 'aria-label': 'Quality' }, JSON.stringify(quality, null, 1)));
      // The quality plots, once the smoother has run (404 before).
      const plots = h('div', { class: 'plots', role: 'region', 'aria-label': 'Quality plots' });
      detailEl.append(plots);
      try {
        const s = await get(`/api/v1/episodes/${encodeURIComponent(id)}/series`);
        seriesPlot(plots.appendChild(h('div')), 'smoothed speed (m/s), turn rate (rad/s)', s.t,
          [['v', s.v_mps ?? []], ['w', s.w_rps ?? []]]);
        seriesPlot(plots.appendChild(h('div')), 'position 1-sigma (m)', s.t, [['sigma', s.sigma_pos_m]]);
        seriesPlot(plots.appendChild(h('div')), 'estimated biases: compass (deg), GPS east/north (m)', s.t,
          [['compass', s.compass_bias_deg], ['gps e', s.gps_bias_e_m ?? []], ['gps n', s.gps_bias_n_m ?? []]]);
      } catch (e) { plots.append(h('p', {}, `Quality plots: ${message(e)}`)); }
    } catch (e) { fill(detailEl, h('p', {}, `Episode ${id}: ${message(e)}`)); }
  }
  load();
  if (selected) show(selected);
  const timer = window.setInterval(load, 5000);
  return () => window.clearInterval(timer);
}
