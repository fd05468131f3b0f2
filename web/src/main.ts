// The dashboard's shell: hash routing (#/fleet, #/robot/ID, #/drive/ID, #/missions,
// #/episodes, #/models, #/admin, #/login), the navigation the user's role allows, and the
// notice shown when fleetd cannot be reached or the live feed went stale.
import './style.css';
import 'uplot/dist/uPlot.min.css';
import { may, onReachable, session, signOut, type Role } from './api';
import { h, fill } from './dom';
import { feed } from './feed';
import { loginPage } from './pages/login';
import { fleetPage } from './pages/fleet';
import { robotPage } from './pages/robot';
import { drivePage } from './pages/drive';
import { missionsPage } from './pages/missions';
import { episodesPage } from './pages/episodes';
import { modelsPage } from './pages/models';
import { adminPage } from './pages/admin';

// A page renders into `root` and answers its cleanup (unsubscribe, stop timers, end sessions).
export type Page = (root: HTMLElement, arg: string) => (() => void) | void;

const routes: Record<string, { page: Page; role: Role; title: string; nav?: boolean }> = {
  fleet: { page: fleetPage, role: 'viewer', title: 'Fleet', nav: true },
  robot: { page: robotPage, role: 'viewer', title: 'Robot' },
  drive: { page: drivePage, role: 'gamer', title: 'Drive' },
  missions: { page: missionsPage, role: 'viewer', title: 'Missions', nav: true },
  episodes: { page: episodesPage, role: 'viewer', title: 'Episodes', nav: true },
  models: { page: modelsPage, role: 'viewer', title: 'Models', nav: true },
  admin: { page: adminPage, role: 'admin', title: 'Admin', nav: true },
};

let cleanup: (() => void) | void;

function render(): void {
  const [, name = '', arg = ''] = location.hash.split('/').map(decodeURIComponent);
  if (cleanup) { try { cleanup(); } catch (e) { console.error(e); } cleanup = undefined; }
  const root = document.getElementById('page')!;
  fill(root);
  renderNav(name);
  if (!session() || name === 'login') {
    feed.stop();
    document.title = 'Sign in · ERZ fleet';
    cleanup = loginPage(root);
    return;
  }
  feed.start();
  const route = routes[name];
  if (!route) { location.hash = '#/fleet'; return; }
  document.title = `${route.title} · ERZ fleet`;
  if (!may(route.role)) {
    fill(root, h('p', { role: 'status' }, `The ${route.title} page needs the ${route.role} role.`));
    return;
  }
  cleanup = route.page(root, arg);
}

function renderNav(current: string): void {
  const nav = document.getElementById('nav')!;
  const who = document.getElementById('whoami')!;
  const s = session();
  if (!s) { fill(nav); fill(who); return; }
  fill(nav, ...Object.entries(routes)
    .filter(([, r]) => r.nav && may(r.role))
    .map(([name, r]) => h('a', { href: `#/${name}`, 'aria-current': name === current ? 'page' : null }, r.title)));
  fill(who, `${s.name} (${s.role}) `,
    h('button', { type: 'button', onclick: () => { signOut(); feed.stop(); location.hash = '#/login'; } }, 'Sign out'));
}

// ---- the connection notice ----
let apiReachable = true;
let lostSince: number | null = null;
function updateNotice(): void {
  const el = document.getElementById('notice')!;
  let text = '';
  if (session() && location.hash !== '#/login') {
    const now = performance.now();
    if (!feed.open) lostSince ??= now; else lostSince = null;
    if (!apiReachable || (lostSince !== null && now - lostSince > 1500)) {
      text = 'Connection to the fleet lost: the fleet service cannot be reached. Retrying…';
    } else if (feed.open && feed.wants('robots') && feed.lastRobots.some((r) => r.online) &&
               feed.lastRobotsAt > 0 &&
               now - feed.lastRobotsAt > 5000) {
      text = `The fleet's live feed is stale: no update for ${((now - feed.lastRobotsAt) / 1000).toFixed(0)} s.`;
    }
  }
  el.hidden = text === '';
  if (el.textContent !== text) el.textContent = text;
}
onReachable((ok) => { apiReachable = ok; updateNotice(); });
feed.onStatus((open) => { if (open) apiReachable = true; updateNotice(); });
window.setInterval(updateNotice, 500);

window.addEventListener('hashchange', render);
if (!location.hash) location.hash = session() ? '#/fleet' : '#/login';
render();
