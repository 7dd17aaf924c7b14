// Bundles the viewer (three.js from node_modules, nothing fetched at run time) into dist/, the
// folder `cargo inbetween view` serves. Run with `npm run build` after `npm ci`.
import { build } from 'esbuild';
import { copyFileSync, mkdirSync, renameSync, rmSync } from 'node:fs';

const tmp = 'dist.partial';
rmSync(tmp, { recursive: true, force: true });
mkdirSync(tmp);
await build({
  entryPoints: ['src/main.js'],
  bundle: true,
  minify: process.env.VIEWER_DEBUG ? false : true,
  format: 'iife',
  target: 'es2020',
  outfile: `${tmp}/viewer.js`,
  legalComments: 'linked',
  logLevel: 'warning',
});
copyFileSync('src/index.html', `${tmp}/index.html`);
copyFileSync('src/style.css', `${tmp}/style.css`);
// Swap the finished folder in whole, so a failed build never leaves a half-written dist/.
rmSync('dist', { recursive: true, force: true });
renameSync(tmp, 'dist');
