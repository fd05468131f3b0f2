// Leaflet maps on the fleet's base layer: the simulator's geo-referenced image that fleetd
// serves (GET /api/v1/map: image + georeference), or a tile URL an operator configured
// (fleetd --tile-url); rovers as markers with heading, state colour and a breadcrumb trail.
import * as L from 'leaflet';
import 'leaflet/dist/leaflet.css';
import iconUrl from 'leaflet/dist/images/marker-icon.png';
import iconRetinaUrl from 'leaflet/dist/images/marker-icon-2x.png';
import shadowUrl from 'leaflet/dist/images/marker-shadow.png';
import { blobUrl, get } from './api';
import type { Robot } from './feed';

// Leaflet finds its default marker images by a CSS trick that bundling breaks: name them.
L.Icon.Default.imagePath = '';
L.Icon.Default.mergeOptions({ iconUrl, iconRetinaUrl, shadowUrl });

// Maps by name, for tests that click at a coordinate (window.erzMaps.missions.latLngToContainerPoint).
const maps: Record<string, L.Map> = {};
(window as any).erzMaps = maps;

// A map in `el`, named `name`, with the fleet's base layer. Resolves when the base layer is set.
export async function fleetMap(el: HTMLElement, name: string,
                               options: L.MapOptions = {}): Promise<L.Map> {
  // Vectors (trails, routes, tracks) on one canvas: many of them redraw far faster than SVG.
  const map = L.map(el, { zoomSnap: 0.25, maxZoom: 22, attributionControl: true, preferCanvas: true, ...options });
  maps[name] = map;
  map.setView([0, 0], 2);
  try {
    const m = await get('/api/v1/map');
    if (m.image) {
      const nw = m.image.north_west, se = m.image.south_east;
      const bounds = L.latLngBounds([se.lat_deg, nw.lon_deg], [nw.lat_deg, se.lon_deg]);
      const url = await blobUrl(m.image.url);
      L.imageOverlay(url, bounds, { alt: 'map of the simulated world' }).addTo(map);
      map.fitBounds(bounds);
      map.setMaxBounds(bounds.pad(0.5));
    }
    if (m.tile_url) {
      L.tileLayer(m.tile_url, { maxZoom: 22, attribution: m.attribution ?? '' }).addTo(map);
    }
    if (!m.image && !m.tile_url) el.dataset.base = 'none';
  } catch {
    el.dataset.base = 'none';  // markers still show, on a plain background
  }
  return map;
}

export function stateColour(r: Robot): string {
  if (!r.online || !r.state) return '#888';
  if (r.state.mode === 'error' || r.state.issues?.some((i) => i.includes('estop'))) return '#d22';
  if (r.state.mode === 'teleop') return '#27d';
  if (r.state.mode === 'mission') return '#1a3';
  return '#e90';
}

export function stateName(r: Robot): string {
  if (!r.state) return 'never heard';
  if (!r.online) return 'offline';
  return r.state.mode;
}

// Heading (ENU, counter-clockwise from east, radians) as a compass bearing in degrees.
export function compassDeg(headingRad: number): number {
  return ((90 - headingRad * 180 / Math.PI) % 360 + 360) % 360;
}

const kTrailPoints = 300;
const kTrailStepM = 1;  // a trail point every metre

interface RoverMarker {
  marker: L.Marker; trail: L.Polyline; arrow: HTMLElement | null; rotation: string; colour: string; state: string;
}

// The rovers on a map: one marker each (an arrow along its heading, in its state's colour),
// and its trail of recent positions. update() takes the robots message's list; it touches the
// DOM only for what changed (the fleet page updates at up to the display's frame rate).
export class RoverLayer {
  private markers = new Map<string, RoverMarker>();
  // `onClick` gets a clicked rover's id; without it the markers take no clicks (a click on
  // one reaches the map, e.g. to place a waypoint).
  constructor(private map: L.Map, private onClick?: (id: string) => void, private trails = true) {}

  update(robots: Robot[]): void {
    for (const r of robots) {
      const s = r.state;
      if (!s || s.lat === null || s.lon === null) continue;
      const at = L.latLng(s.lat, s.lon);
      let m = this.markers.get(r.id);
      if (!m) {
        const icon = L.divIcon({
          className: 'rover-icon',
          html: `<svg class="rover-arrow" viewBox="0 0 24 24" aria-hidden="true"><path d="M12 1 22 23 12 17 2 23Z"/></svg>` +
            `<span class="rover-label">${r.id}</span>`,
          iconSize: [24, 24], iconAnchor: [12, 12],
        });
        const marker = L.marker(at, { icon, title: r.id, alt: r.id, interactive: !!this.onClick,
          keyboard: !!this.onClick }).addTo(this.map);
        marker.on('click', () => this.onClick?.(r.id));
        const trail = L.polyline([at], { color: '#27d', weight: 2, opacity: 0.6, interactive: false });
        if (this.trails) trail.addTo(this.map);
        m = { marker, trail, arrow: null, rotation: '', colour: '', state: '' };
        this.markers.set(r.id, m);
      }
      m.marker.setLatLng(at);
      m.arrow ??= m.marker.getElement()?.querySelector('.rover-arrow') as HTMLElement | null;  // an <svg>
      const rotation = `rotate(${compassDeg(s.heading_rad ?? 0).toFixed(0)}deg)`;
      const colour = stateColour(r);
      const state = stateName(r);
      if (m.arrow && rotation !== m.rotation) { m.arrow.style.transform = rotation; m.rotation = rotation; }
      if (m.arrow && colour !== m.colour) { m.arrow.style.setProperty('--c', colour); m.colour = colour; }
      if (state !== m.state) { m.marker.getElement()?.setAttribute('data-state', state); m.state = state; }
      const pts = m.trail.getLatLngs() as L.LatLng[];
      if (pts[pts.length - 1].distanceTo(at) >= kTrailStepM) {
        if (pts.length >= kTrailPoints) pts.shift();
        m.trail.addLatLng(at);
      }
    }
  }

  position(id: string): L.LatLng | null { return this.markers.get(id)?.marker.getLatLng() ?? null; }
}

export { L };
