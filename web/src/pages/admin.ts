// Admin: the users with their roles, and the audit log (newest first).
import { get, message } from '../api';
import { fill, h, table, time } from '../dom';

export function adminPage(root: HTMLElement): void {
  const usersEl = h('section', { 'aria-label': 'Users' }, h('p', {}, 'loading…'));
  const auditEl = h('section', { 'aria-label': 'Audit log' });
  root.append(h('h1', {}, 'Admin'), usersEl, auditEl,
    h('p', { class: 'help' }, 'Users and tokens are made with fleetctl users add / tokens (see docs).'));
  (async () => {
    try {
      const users: any[] = await get('/api/v1/users');
      fill(usersEl, table<any>('Users', [['Name', (u) => u.name], ['Role', (u) => u.role],
        ['Created', (u) => time(u.created_unix_s)]], users));
      const audit: any[] = await get('/api/v1/audit?limit=500');
      audit.reverse();
      fill(auditEl, table<any>('Audit log', [['#', (a) => a.id], ['Time', (a) => time(a.t_unix_s)],
        ['Actor', (a) => a.actor], ['Action', (a) => a.action], ['Target', (a) => a.target],
        ['Detail', (a) => typeof a.detail === 'string' ? a.detail : JSON.stringify(a.detail)]], audit.slice(0, 200)));
    } catch (e) { fill(usersEl, h('p', {}, `Admin: ${message(e)}`)); }
  })();
}
