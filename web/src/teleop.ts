// Teleop input: keyboard (WASD and arrow keys) and the Gamepad API (left stick, with a dead
// zone) turned into drive commands sent over the feed at kRateHz while any input is held; a
// stop (three times) on release, when the window loses focus and when the tab is hidden.
import { feed } from './feed';

export const kRateHz = 15;
export const kDeadZone = 0.15;
const kLinear = 1.0;   // full forward with a key held
const kAngular = 0.7;  // turn rate with a key held (normalized, + is left)

const kKeys: Record<string, [number, number]> = {
  w: [1, 0], arrowup: [1, 0], s: [-1, 0], arrowdown: [-1, 0],
  a: [0, 1], arrowleft: [0, 1], d: [0, -1], arrowright: [0, -1],
};

export function deadZone(v: number): number {
  return Math.abs(v) < kDeadZone ? 0 : Math.sign(v) * (Math.abs(v) - kDeadZone) / (1 - kDeadZone);
}

export interface TeleopLoop {
  command(): { linear: number; angular: number };
  stop(): void;  // ends the loop (with a stop command)
}

// Sends the session's commands until stop(). `onSend` sees each command that went out.
export function teleopLoop(session: () => string | null,
                           onSend: (linear: number, angular: number) => void): TeleopLoop {
  const held = new Set<string>();
  let stopsOwed = 0;
  const keyOf = (e: KeyboardEvent) => e.key.toLowerCase();
  const editing = (e: KeyboardEvent) => e.target instanceof HTMLInputElement ||
    e.target instanceof HTMLTextAreaElement || e.target instanceof HTMLSelectElement;
  const down = (e: KeyboardEvent) => {
    if (editing(e) || !(keyOf(e) in kKeys) || e.ctrlKey || e.metaKey || e.altKey) return;
    e.preventDefault();
    held.add(keyOf(e));
  };
  const up = (e: KeyboardEvent) => { if (held.delete(keyOf(e))) e.preventDefault(); };
  const release = () => { held.clear(); stopsOwed = 3; tick(); };
  const visibility = () => { if (document.hidden) release(); };

  const command = () => {
    let linear = 0, angular = 0;
    for (const k of held) { linear += kKeys[k][0] * kLinear; angular += kKeys[k][1] * kAngular; }
    for (const pad of navigator.getGamepads?.() ?? []) {
      if (!pad || pad.axes.length < 2) continue;
      linear += -deadZone(pad.axes[1]);
      angular += -deadZone(pad.axes[pad.axes.length >= 4 ? 2 : 0]);
    }
    const clamp = (v: number) => Math.max(-1, Math.min(1, v));
    return { linear: clamp(linear), angular: clamp(angular) };
  };
  let moving = false;
  const send = (linear: number, angular: number) => {
    const s = session();
    if (!s) return;
    if (feed.sendNow({ type: 'teleop', session: s, linear, angular, sent_unix_s: Date.now() / 1000 })) {
      onSend(linear, angular);
    }
  };
  function tick() {
    const c = command();
    const nonzero = c.linear !== 0 || c.angular !== 0;
    if (nonzero) {
      send(c.linear, c.angular);
    } else if (moving || stopsOwed > 0) {
      send(0, 0);
      stopsOwed = moving ? 2 : stopsOwed - 1;
    }
    moving = nonzero;
  }
  const timer = window.setInterval(tick, 1000 / kRateHz);
  window.addEventListener('keydown', down);
  window.addEventListener('keyup', up);
  window.addEventListener('blur', release);
  document.addEventListener('visibilitychange', visibility);
  return {
    command,
    stop() {
      held.clear();
      send(0, 0);
      window.clearInterval(timer);
      window.removeEventListener('keydown', down);
      window.removeEventListener('keyup', up);
      window.removeEventListener('blur', release);
      document.removeEventListener('visibilitychange', visibility);
    },
  };
}
