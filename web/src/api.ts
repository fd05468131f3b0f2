// The control plane's REST API (fleetd, /api/v1): the signed-in session, requests with its
// Bearer token, and the connection state shown by the page's notice.

export type Role = 'viewer' | 'gamer' | 'operator' | 'admin';
const kRank: Record<Role, number> = { viewer: 0, gamer: 1, operator: 2, admin: 3 };

export interface Session { token: string; role: Role; name: string; expires_unix_s: number }

export class ApiError extends Error {
  constructor(public status: number, public detail: string, public body: any) {
    super(`${status}: ${detail}`);
  }
}

const kStorageKey = 'erz.session';

export function session(): Session | null {
  try {
    const s = JSON.parse(localStorage.getItem(kStorageKey) ?? 'null') as Session | null;
    if (s && s.expires_unix_s > Date.now() / 1000) return s;
  } catch { /* a damaged entry is no session */ }
  return null;
}

// Whether the signed-in user's role is `role` or above.
export function may(role: Role): boolean {
  const s = session();
  return !!s && kRank[s.role] >= kRank[role];
}

export async function signIn(username: string, password: string): Promise<Session> {
  const r = await request('POST', '/api/v1/login', { username, password }, false);
  const s: Session = { token: r.token, role: r.role, name: username, expires_unix_s: r.expires_unix_s };
  localStorage.setItem(kStorageKey, JSON.stringify(s));
  return s;
}

export function signOut(): void {
  const s = session();
  localStorage.removeItem(kStorageKey);
  if (s) fetch('/api/v1/logout', { method: 'POST', headers: { Authorization: `Bearer ${s.token}` } })
    .catch(() => undefined);
}

// Listeners of the API's reachability (false after a request failed to reach fleetd).
type ReachListener = (reachable: boolean) => void;
const reachListeners = new Set<ReachListener>();
export function onReachable(f: ReachListener): () => void {
  reachListeners.add(f);
  return () => reachListeners.delete(f);
}
function reached(ok: boolean): void { for (const f of reachListeners) f(ok); }

// Calls the API; answers the parsed JSON body (null for an empty one). Throws ApiError with
// fleetd's "detail" for a 4xx/5xx answer, and a TypeError when fleetd cannot be reached.
// A 401 signs the user out (the token expired or was revoked).
export async function request(method: string, path: string, body?: unknown,
                              auth = true): Promise<any> {
  const headers: Record<string, string> = {};
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  const s = session();
  if (auth && s) headers.Authorization = `Bearer ${s.token}`;
  let r: Response;
  try {
    r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    reached(false);
    throw e;
  }
  reached(true);
  const text = await r.text();
  let json: any = null;
  try { json = text ? JSON.parse(text) : null; } catch { json = { detail: text }; }
  if (!r.ok) {
    if (r.status === 401 && auth) {
      localStorage.removeItem(kStorageKey);
      location.hash = '#/login';
    }
    throw new ApiError(r.status, json?.detail ?? r.statusText, json);
  }
  return json;
}

export const get = (path: string) => request('GET', path);
export const post = (path: string, body?: unknown) => request('POST', path, body ?? {});

// An image (camera frame, map, plot) that needs the Bearer header, as a blob URL. The caller
// revokes it (URL.revokeObjectURL) when done.
export async function blobUrl(path: string): Promise<string> {
  const s = session();
  const r = await fetch(path, { headers: s ? { Authorization: `Bearer ${s.token}` } : {} });
  if (!r.ok) throw new ApiError(r.status, r.statusText, null);
  return URL.createObjectURL(await r.blob());
}

export function message(e: unknown): string {
  if (e instanceof ApiError) return e.detail;
  if (e instanceof TypeError) return 'the fleet service cannot be reached';
  return String(e);
}
