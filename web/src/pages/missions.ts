// Missions: click the map to add waypoints (drag a waypoint to move it, right-click it to
// remove it), choose a rover, "Dispatch"; the running missions' live progress, "Abort", and the
// mission history with who dispatched what.
import { get, may, message, post } from '../api';
import { fill, fmt, h, table, time } from '../dom';
import { feed, type Robot } from '../feed';
import { fleetMap, L, RoverLayer } from '../map';

interface Mission {
  id: string; robot: string; waypoints: { lat: number; lon: number }[]; dispatched_by: string;
  created_unix_s: number; state: string; message: string; waypoint_index: number;
  progress: number; distance_left_m: number | null;
}
const isFinal = (s: string) => s === 'completed' || s === 'failed' || s === 'canceled';

export function missionsPage(root: HTMLElement): () => void {
  const operator = may('operator');
  const mapEl = h('div', { class: 'map', id: 'mission-map', role: 'region', 'aria-label': 'Mission map' });
  const rover = h('select', { id: 'mission-robot' });
  const wpList = h('ol', { 'aria-label': 'Waypoints' });
  const radius = h('input', { id: 'mission-radius', type: 'number', min: 0.5, max: 100, step: 0.5, value: 1.5 });
  const status = h('p', { role: 'status', class: 'status', id: 'mission-status' });
  const dispatchBtn = h('button', { type: 'button', onclick: () => dispatch() }, 'Dispatch');
  const clearBtn = h('button', { type: 'button', onclick: () => { for (const m of [...wps]) remove(m); } }, 'Clear waypoints');
  const historyEl = h('section', { 'aria-label': 'Mission history' });
  const planner = operator
    ? h('section', { class: 'planner', 'aria-label': 'Plan a mission' },
        h('h2', {}, 'Plan'),
        h('p', { class: 'help' }, 'Click the map to add a waypoint; drag one to move it; right-click it to remove it.'),
        h('label', { for: 'mission-robot' }, 'Rover'), rover, ' ',
        h('label', { for: 'mission-radius' }, 'Arrival radius (m)'), radius, wpList,
        h('div', { class: 'buttons' }, dispatchBtn, clearBtn))
    : h('p', { class: 'help' }, 'Missions are dispatched by operators.');
  root.append(h('h1', {}, 'Missions'), status,
    h('div', { class: 'split' }, mapEl, h('div', { class: 'side' }, planner)), historyEl);

  const wps: L.Marker[] = [];
  let map: L.Map | null = null;
  let route: L.Polyline | null = null;
  let layer: RoverLayer | null = null;
  let missions: Mission[] = [];
  let running: L.LayerGroup | null = null;  // the routes of missions not finished yet
  const renderWaypoints = () => {
    wps.forEach((m, i) => m.setTooltipContent(`waypoint ${i + 1}`));
    route?.setLatLngs(wps.map((m) => m.getLatLng()));
    fill(wpList, ...wps.map((m, i) => {
      const p = m.getLatLng();
      return h('li', {}, `${p.lat.toFixed(6)}, ${p.lng.toFixed(6)} `,
        h('button', { type: 'button', 'aria-label': `Remove waypoint ${i + 1}`, onclick: () => remove(m) }, '✕'));
    }));
  };
  const remove = (m: L.Marker) => {
    const i = wps.indexOf(m);
    if (i >= 0) wps.splice(i, 1);
    m.remove();
    renderWaypoints();
  };
  fleetMap(mapEl, 'missions').then((m) => {
    map = m;
    layer = new RoverLayer(m, undefined, false);
    layer.update(feed.lastRobots);
    route = L.polyline([], { color: '#d72', dashArray: '6 4', interactive: false }).addTo(m);
    running = L.layerGroup().addTo(m);
    renderMissions();
    if (!operator) return;
    m.on('click', (ev: L.LeafletMouseEvent) => {
      const marker = L.marker(ev.latlng, { draggable: true, title: `waypoint ${wps.length + 1}`, alt: 'waypoint' })
        .bindTooltip(`waypoint ${wps.length + 1}`, { permanent: true, direction: 'top', offset: [-15, -10] })
        .addTo(m);
      marker.on('drag', renderWaypoints);
      marker.on('contextmenu', () => remove(marker));
      wps.push(marker);
      renderWaypoints();
    });
  });

  async function dispatch() {
    if (!rover.value) { status.textContent = 'Choose a rover first.'; return; }
    if (!wps.length) { status.textContent = 'Click the map to add waypoints first.'; return; }
    try {
      const robot = rover.value;
      const m: Mission = await post('/api/v1/missions', {
        robot,
        waypoints: wps.map((w) => ({ lat: w.getLatLng().lat, lon: w.getLatLng().lng, radius_m: Number(radius.value) || 1 })),
      });
      status.textContent = `Mission ${m.id} dispatched to ${robot}`;
      for (const w of [...wps]) remove(w);
      loadMissions();
    } catch (e) { status.textContent = `Dispatch failed: ${message(e)}`; }
  }
  async function abort(id: string) {
    try {
      await post(`/api/v1/missions/${id}/abort`);
      status.textContent = `Abort of mission ${id} sent`;
    } catch (e) { status.textContent = `Abort failed: ${message(e)}`; }
    loadMissions();
  }
  function renderMissions() {
    running?.clearLayers();
    for (const m of missions.filter((x) => !isFinal(x.state))) {
      const pts = m.waypoints.map((w) => L.latLng(w.lat, w.lon));
      L.polyline(pts, { color: '#1a3', weight: 3, interactive: false }).addTo(running!);
      pts.forEach((p, i) => L.circleMarker(p, { radius: 5, color: i < m.waypoint_index ? '#888' : '#1a3', interactive: false })
        .bindTooltip(`${m.id} waypoint ${i + 1}`).addTo(running!));
    }
    fill(historyEl, table<Mission>('Missions', [
      ['Mission', (m) => m.id], ['Rover', (m) => m.robot], ['By', (m) => m.dispatched_by],
      ['Dispatched', (m) => time(m.created_unix_s)],
      ['State', (m) => h('span', { 'data-mission-state': m.state }, m.state)],
      ['Progress', (m) => h('progress', { max: 1, value: m.progress ?? 0, 'aria-label': `Progress of ${m.id}` })],
      ['Waypoint', (m) => `${Math.min(m.waypoint_index + 1, m.waypoints.length)}/${m.waypoints.length}`],
      ['Left', (m) => m.distance_left_m === null ? '–' : `${fmt(m.distance_left_m)} m`],
      ['', (m) => operator && !isFinal(m.state)
        ? h('button', { type: 'button', 'aria-label': `Abort ${m.id}`, onclick: () => abort(m.id) }, 'Abort') : m.message],
    ], missions, (m) => ({ 'data-mission': m.id })));
  }
  let loading = false, again = false;
  async function loadMissions() {
    if (loading) { again = true; return; }
    loading = true;
    try { missions = await get('/api/v1/missions?limit=50'); renderMissions(); } catch { /* notice shows it */ }
    loading = false;
    if (again) { again = false; loadMissions(); }
  }
  const showRobots = (robots: Robot[]) => {
    layer?.update(robots);
    const ids = robots.map((r) => r.id);
    if ([...rover.options].map((o) => o.value).join() !== ids.join()) {
      const keep = rover.value;
      fill(rover, ...ids.map((id) => h('option', { value: id }, id)));
      if (ids.includes(keep)) rover.value = keep;
    }
  };
  showRobots(feed.lastRobots);
  loadMissions();
  const off = [feed.subscribe(['robots', 'missions']), feed.on('robots', (m) => showRobots(m.robots)),
    feed.on('mission', () => loadMissions())];
  return () => { off.forEach((f) => f()); void map; };
}
