// Fleet: every rover on the map (heading, state colour, trail) and in a table, live over the
// WebSocket's robots topic. Clicking a rover centres the map on it and opens its page.
import { may } from '../api';
import { ago, fill, fmt, h } from '../dom';
import { feed, type Robot } from '../feed';
import { fleetMap, RoverLayer, stateColour, stateName } from '../map';

export function fleetPage(root: HTMLElement): () => void {
  const mapEl = h('div', { class: 'map', id: 'fleet-map', role: 'region', 'aria-label': 'Fleet map' });
  const tableEl = h('div', { class: 'side' });
  root.append(h('h1', {}, 'Fleet'), h('div', { class: 'split' }, mapEl, tableEl));
  let layer: RoverLayer | null = null;
  let latest: Robot[] = feed.lastRobots;
  fleetMap(mapEl, 'fleet').then((map) => {
    layer = new RoverLayer(map, (id) => open(id));
    layer.update(latest);
  });
  const open = (id: string) => {
    const at = layer?.position(id);
    if (at) (window as any).erzMaps.fleet.setView(at, Math.max((window as any).erzMaps.fleet.getZoom(), 19));
    location.hash = `#/robot/${encodeURIComponent(id)}`;
  };
  // The markers move on every message; the table is drawn at most once a second.
  let tableDue: number | undefined;
  const show = (robots: Robot[]) => {
    latest = robots;
    layer?.update(robots);
    tableDue ??= window.setTimeout(() => { tableDue = undefined; drawTable(latest); }, 1000);
  };
  // The table is kept, one row per rover, and only cells whose text changed are written (a
  // rebuilt table of 100 rovers costs the page frames).
  const body = h('tbody');
  const caption = h('caption');
  tableEl.append(h('table', { class: 'fleet-table' }, caption,
    h('thead', {}, h('tr', {}, ...['Robot', 'State', 'Battery', 'Model', 'Mission', 'Driver', 'Last seen', '']
      .map((c) => h('th', { scope: 'col' }, c)))), body));
  const rows = new Map<string, { tr: HTMLTableRowElement; cells: HTMLTableCellElement[]; state: HTMLElement; values: string[] }>();
  const drawTable = (robots: Robot[]) => {
    caption.textContent = `${robots.length} robots`;
    const seen = new Set<string>();
    for (const r of robots) {
      seen.add(r.id);
      let row = rows.get(r.id);
      if (!row) {
        const state = h('span', { class: 'state' });
        const cells = Array.from({ length: 8 }, () => h('td'));
        cells[0].append(h('a', { href: `#/robot/${encodeURIComponent(r.id)}`,
          onclick: (ev: Event) => { ev.preventDefault(); open(r.id); } }, r.id));
        cells[1].append(state);
        const tr = h('tr', { 'data-robot': r.id }, ...cells);
        body.append(tr);
        row = { tr, cells, state, values: [] };
        rows.set(r.id, row);
      }
      const values = [stateName(r), stateColour(r), `${fmt(r.state?.battery_pct, 0)} %`, r.state?.model_version || '–',
        r.state?.mission_id || '–', r.teleop_driver ?? '–', ago(r.last_seen_unix_s), String(may('gamer') && r.online)];
      values.forEach((v, i) => {
        if (row!.values[i] === v) return;
        if (i === 0) row!.state.textContent = v;
        else if (i === 1) row!.state.style.setProperty('--c', v);
        else if (i === 7) fill(row!.cells[7], v === 'true' && h('a', { href: `#/drive/${encodeURIComponent(r.id)}`,
          class: 'button', 'aria-label': `Drive ${r.id}` }, 'Drive'));
        else row!.cells[i].textContent = v;
      });
      row.values = values;
    }
    for (const [id, row] of rows) if (!seen.has(id)) { row.tr.remove(); rows.delete(id); }
  };
  show(latest);
  const off = [feed.subscribe(['robots']), feed.on('robots', (m) => show(m.robots))];
  const tick = window.setInterval(() => drawTable(latest), 2000);  // "last seen" ages
  return () => { off.forEach((f) => f()); window.clearInterval(tick); window.clearTimeout(tableDue); };
}
