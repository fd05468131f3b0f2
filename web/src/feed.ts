// The live feed: one WebSocket to fleetd (/api/v1/ws) shared by the pages. Pages subscribe to
// topics ("robots", "missions", "games", "camera:ID") and get their messages; the socket
// reconnects after it is lost (every second) and subscribes again. Camera frames arrive as
// binary messages: a 2-byte big-endian header length, a JSON header {robot, t_unix_s, seq},
// then the JPEG.
import { session } from './api';

export interface Robot {
  id: string;
  online: boolean;
  state: null | {
    t_unix_s: number; lat: number | null; lon: number | null; fix: string;
    heading_rad: number | null; battery_pct: number | null; speed_mps: number | null;
    mode: string; mission_id: string; model_version: string; issues: string[];
    teleop_latency_s: number | null;
    command?: { linear: number; angular: number };
  };
  last_seen_unix_s: number | null;
  mission: any;
  teleop_driver: string | null;
  camera_unix_s: number | null;
}

export interface Frame { robot: string; t_unix_s: number; seq: number; jpeg: Blob }

type Handler = (msg: any) => void;

class Feed {
  private ws: WebSocket | null = null;
  private handlers = new Map<string, Set<Handler>>();  // by message type
  private topics = new Map<string, number>();  // topic -> number of pages that want it
  private frameHandlers = new Set<(f: Frame) => void>();
  private statusHandlers = new Set<(open: boolean) => void>();
  private retry: number | undefined;
  private pingId = 0;
  private pings = new Map<number, number>();  // id -> performance.now() when sent
  open = false;
  lastRobots: Robot[] = [];
  lastRobotsAt = 0;  // performance.now() of the latest robots message
  rttMs: number | null = null;

  start(): void {
    if (this.ws || !session()) return;
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const ws = new WebSocket(`${proto}//${location.host}/api/v1/ws?token=${encodeURIComponent(session()!.token)}`);
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    ws.onopen = () => {
      this.open = true;
      this.statusChanged();
      if (this.topics.size) this.sendNow({ type: 'subscribe', topics: [...this.topics.keys()] });
    };
    ws.onmessage = (ev) => this.onMessage(ev.data);
    ws.onclose = () => {
      this.ws = null;
      if (this.open) { this.open = false; this.statusChanged(); }
      if (session()) this.retry = window.setTimeout(() => this.start(), 1000);
    };
  }

  stop(): void {
    window.clearTimeout(this.retry);
    const ws = this.ws;
    this.ws = null;
    this.open = false;
    if (ws) { ws.onclose = null; ws.close(); }
  }

  // Subscribes to `topics` until the returned function is called.
  subscribe(topics: string[]): () => void {
    const fresh = topics.filter((t) => !this.topics.has(t));
    if (fresh.includes('robots')) this.lastRobotsAt = Math.max(this.lastRobotsAt, performance.now());
    for (const t of topics) this.topics.set(t, (this.topics.get(t) ?? 0) + 1);
    if (fresh.length) this.sendNow({ type: 'subscribe', topics: fresh });
    return () => {
      const gone: string[] = [];
      for (const t of topics) {
        const n = (this.topics.get(t) ?? 1) - 1;
        if (n <= 0) { this.topics.delete(t); gone.push(t); } else this.topics.set(t, n);
      }
      if (gone.length) this.sendNow({ type: 'unsubscribe', topics: gone });
    };
  }

  // True while some page wants `topic`.
  wants(topic: string): boolean { return this.topics.has(topic); }

  on(type: string, f: Handler): () => void {
    if (!this.handlers.has(type)) this.handlers.set(type, new Set());
    this.handlers.get(type)!.add(f);
    return () => this.handlers.get(type)!.delete(f);
  }
  onFrame(f: (frame: Frame) => void): () => void {
    this.frameHandlers.add(f);
    return () => this.frameHandlers.delete(f);
  }
  onStatus(f: (open: boolean) => void): () => void {
    this.statusHandlers.add(f);
    return () => this.statusHandlers.delete(f);
  }

  // Sends a message when the socket is open; answers whether it went out.
  sendNow(msg: unknown): boolean {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }

  // Handles `msg` as if it came from fleetd (the bench harness feeds synthetic fleets with it).
  inject(msg: unknown): void { this.onMessage(JSON.stringify(msg)); }

  // A ping whose pong updates rttMs.
  ping(): void {
    const id = ++this.pingId;
    if (this.sendNow({ type: 'ping', id, t: Date.now() / 1000 })) this.pings.set(id, performance.now());
    if (this.pings.size > 20) this.pings.delete(this.pings.keys().next().value!);
  }

  private statusChanged(): void { for (const f of this.statusHandlers) f(this.open); }

  private onMessage(data: string | ArrayBuffer): void {
    if (typeof data !== 'string') {
      const bytes = new Uint8Array(data);
      const n = (bytes[0] << 8) | bytes[1];
      const header = JSON.parse(new TextDecoder().decode(bytes.subarray(2, 2 + n)));
      const frame: Frame = { ...header, jpeg: new Blob([bytes.subarray(2 + n)], { type: 'image/jpeg' }) };
      for (const f of this.frameHandlers) f(frame);
      return;
    }
    const msg = JSON.parse(data);
    if (msg.type === 'robots') {
      this.lastRobots = msg.robots;
      this.lastRobotsAt = performance.now();
    } else if (msg.type === 'pong') {
      const sent = this.pings.get(msg.id);
      if (sent !== undefined) { this.rttMs = performance.now() - sent; this.pings.delete(msg.id); }
    }
    for (const f of this.handlers.get(msg.type) ?? []) f(msg);
  }
}

export const feed = new Feed();
(window as any).erzFeed = feed;  // for the bench harness (web/bench/perf.mjs)
