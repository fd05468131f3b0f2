// Admin: the users with their roles, the API tokens (made here for scripts, the secret shown
// once; revoked here), and the audit log (newest first).
import { get, message, post, request } from '../api';
import { fill, h, table, time } from '../dom';

interface Token {
  id: string; kind: string; subject: string; role: string;
  created_unix_s: number; expires_unix_s: number | null;
}

export function adminPage(root: HTMLElement): void {
  const usersEl = h('section', { 'aria-label': 'Users' }, h('p', {}, 'loading…'));
  const tokensEl = h('section', { 'aria-label': 'Tokens' });
  const auditEl = h('section', { 'aria-label': 'Audit log' });
  const made = h('p', { role: 'status', class: 'status', id: 'token-made' });
  const name = h('input', { type: 'text', id: 'token-name', required: true, pattern: '[A-Za-z0-9._:-]{1,64}' });
  const role = h('select', { id: 'token-role' },
    ...['viewer', 'gamer', 'operator', 'admin'].map((r) => h('option', { value: r }, r)));
  const form = h('form', { 'aria-label': 'New API token', class: 'inline-form' },
    h('label', { for: 'token-name' }, 'Token name'), name,
    h('label', { for: 'token-role' }, 'Token role'), role,
    h('button', { type: 'submit' }, 'Create token'));
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    try {
      const t = await post('/api/v1/tokens', { name: name.value, role: role.value });
      made.textContent = `Token ${t.id} for ${t.name} (${t.role}): ${t.token} — shown once, copy it now.`;
      name.value = '';
      await load();
    } catch (e) { made.textContent = `Create token: ${message(e)}`; }
  });
  root.append(h('h1', {}, 'Admin'), usersEl, h('h2', {}, 'Tokens'), form, made, tokensEl, auditEl,
    h('p', { class: 'help' }, 'Users are made with fleetctl users add (see docs).'));

  async function revoke(t: Token) {
    try {
      await request('DELETE', `/api/v1/tokens/${encodeURIComponent(t.id)}`);
      made.textContent = `Token ${t.id} revoked`;
      await load();
    } catch (e) { made.textContent = `Revoke ${t.id}: ${message(e)}`; }
  }

  async function load() {
    try {
      const users: any[] = await get('/api/v1/users');
      fill(usersEl, table<any>('Users', [['Name', (u) => u.name], ['Role', (u) => u.role],
        ['Created', (u) => time(u.created_unix_s)]], users));
      const tokens: Token[] = await get('/api/v1/tokens');
      fill(tokensEl, table<Token>('Tokens', [['ID', (t) => t.id], ['Kind', (t) => t.kind],
        ['Name', (t) => t.subject], ['Role', (t) => t.role], ['Created', (t) => time(t.created_unix_s)],
        ['Expires', (t) => (t.expires_unix_s === null ? 'never' : time(t.expires_unix_s))],
        ['', (t) => h('button', { type: 'button', 'aria-label': `Revoke ${t.id}`, onclick: () => revoke(t) }, 'Revoke')]],
      tokens, (t) => ({ 'data-token': t.id })));
      const audit: any[] = await get('/api/v1/audit?limit=500');
      audit.reverse();
      fill(auditEl, table<any>('Audit log', [['#', (a) => a.id], ['Time', (a) => time(a.t_unix_s)],
        ['Actor', (a) => a.actor], ['Action', (a) => a.action], ['Target', (a) => a.target],
        ['Detail', (a) => typeof a.detail === 'string' ? a.detail : JSON.stringify(a.detail)]], audit.slice(0, 200)));
    } catch (e) { fill(usersEl, h('p', {}, `Admin: ${message(e)}`)); }
  }
  load();
}
