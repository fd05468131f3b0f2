// Builds the dashboard into one folder that fleetd serves (fleetd --web DIR):
//   node build.mjs [OUT_DIR]      (default ../build/web)
// index.html, app.js (TypeScript bundled with Leaflet and uPlot), app.css (with Leaflet's and
// uPlot's CSS) and the images the CSS names. Everything is local: the page loads nothing from
// the internet.
import * as esbuild from 'esbuild';
import { copyFileSync, mkdirSync } from 'node:fs';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const out = resolve(process.argv[2] ?? join(here, '..', 'build', 'web'));
mkdirSync(out, { recursive: true });
await esbuild.build({
  entryPoints: { app: join(here, 'src', 'main.ts') },
  bundle: true,
  outdir: out,
  format: 'iife',
  target: 'es2022',
  minify: true,
  sourcemap: true,
  // Images that the CSS names (Leaflet's layer and marker icons) are copied beside app.css.
  loader: { '.png': 'file', '.svg': 'file' },
  assetNames: 'images/[name]-[hash]',
  logLevel: 'warning',
});
copyFileSync(join(here, 'index.html'), join(out, 'index.html'));
console.log(`web: built ${out}`);
