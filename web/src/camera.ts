// A live camera view: the robot's front frames from the feed (camera:ID) shown in an <img>
// through blob URLs; the age of the shown frame is kept for the HUD (data-age-ms).
import { h } from './dom';
import { feed } from './feed';

const shownAges: number[] = [];
(window as any).erzCameraAges = shownAges;

export function cameraView(robot: string, cls = 'camera'): { el: HTMLElement; stop: () => void } {
  const img = h('img', { class: cls, alt: `${robot} front camera` });
  const caption = h('figcaption', {}, 'waiting for the camera…');
  const el = h('figure', { class: `${cls}-box` }, img, caption);
  let url: string | null = null;
  let frames = 0;
  const offFrame = feed.onFrame((f) => {
    if (f.robot !== robot) return;
    const next = URL.createObjectURL(f.jpeg);
    img.onload = () => {
      if (url && url !== next) URL.revokeObjectURL(url);
      url = next;
      // The age of each frame when it is on screen (decoded), for the bench harness.
      shownAges.push(Date.now() - f.t_unix_s * 1000);
      if (shownAges.length > 5000) shownAges.shift();
    };
    img.src = next;
    frames++;
    const age = Date.now() - f.t_unix_s * 1000;
    el.dataset.frames = String(frames);
    el.dataset.ageMs = age.toFixed(0);
    caption.textContent = `frame ${f.seq}, ${Math.max(0, age).toFixed(0)} ms old`;
  });
  const offTopic = feed.subscribe([`camera:${robot}`]);
  return { el, stop: () => { offFrame(); offTopic(); if (url) URL.revokeObjectURL(url); } };
}
