// Browser tests of `cargo inbetween view`, in Debian's Chromium (headless, driven by puppeteer-core; no
// browser download). Run from viewer/ after `npm ci && npm run build`:
//
//   INBETWEEN=../target/release/inbetween npm test
//
// They make a real predict output (the shipped model on the heavy character and an embedded CMU
// take), serve it with `inbetween view`, and check the page in the browser: three figures in their
// places, the gap and penetration marked, the frame counter after scrubbing, the proxies toggling,
// no console errors; a broken and a missing GLB show an error on the page. The screenshot is kept
// in $VIEWER_SCREENSHOT (default test/out/viewer-heavy.png).
import { spawn, execFileSync } from 'node:child_process';
import { mkdtempSync, writeFileSync, mkdirSync, readFileSync, rmSync, renameSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname, resolve } from 'node:path';
import assert from 'node:assert/strict';
import puppeteer from 'puppeteer-core';
import { PNG } from 'pngjs';

const root = resolve('..');
const inbetween = resolve(process.env.INBETWEEN ?? join(root, 'target/release/inbetween'));
const chromium = process.env.CHROMIUM ?? '/usr/bin/chromium';
const screenshotOut = resolve(process.env.VIEWER_SCREENSHOT ?? 'test/out/viewer-heavy.png');
const work = mkdtempSync(join(tmpdir(), 'viewer-test-'));
const servers = [];
let failures = 0;

async function test(name, body) {
  const started = Date.now();
  try {
    await body();
    console.log(`ok   ${name} (${((Date.now() - started) / 1000).toFixed(1)} s)`);
  } catch (err) {
    failures += 1;
    console.log(`FAIL ${name}\n${err && err.stack ? err.stack : err}`);
  }
}

// Starts `inbetween view FILE --no-open` and resolves to the URL it prints.
function serve(file) {
  return new Promise((resolvePromise, reject) => {
    const child = spawn(inbetween, ['view', file, '--no-open', '--viewer-dir', resolve('dist')], {
      stdio: ['ignore', 'pipe', 'pipe'],
    });
    servers.push(child);
    let out = '';
    let err = '';
    const timer = setTimeout(() => reject(new Error(`inbetween view printed no URL in 20 s: ${out} ${err}`)), 20000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/http:\/\/127\.0\.0\.1:\d+\//);
      if (m) {
        clearTimeout(timer);
        resolvePromise(m[0]);
      }
    });
    child.stderr.on('data', (d) => (err += d));
    child.on('exit', (code) => reject(new Error(`inbetween view exited (${code}): ${err}`)));
  });
}

async function openPage(browser, url) {
  const page = await browser.newPage();
  await page.setViewport({ width: 1280, height: 720 });
  const errors = [];
  page.on('console', (msg) => {
    if (msg.type() === 'error') errors.push(msg.text());
  });
  page.on('pageerror', (err) => errors.push(err.message));
  await page.goto(url, { waitUntil: 'load' });
  await page.waitForFunction(() => window.viewer && window.viewer.status !== 'loading', { timeout: 30000 });
  return { page, errors };
}

const nextFrames = (page) =>
  page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));

async function shot(page) {
  const bytes = await page.screenshot({ type: 'png' });
  return { bytes, png: PNG.sync.read(Buffer.from(bytes)) };
}

const pixel = (png, x, y) => {
  const i = (png.width * Math.round(y) + Math.round(x)) * 4;
  return [png.data[i], png.data[i + 1], png.data[i + 2]];
};

// Pixels of a box (screen coordinates) that satisfy `test`.
function count(png, box, test) {
  let n = 0;
  for (let y = Math.max(0, Math.floor(box.y)); y < Math.min(png.height, box.y + box.height); y++)
    for (let x = Math.max(0, Math.floor(box.x)); x < Math.min(png.width, box.x + box.width); x++)
      if (test(pixel(png, x, y))) n += 1;
  return n;
}

const HUES = {
  model: ([r, g, b]) => b > r + 40 && b > g + 10,
  baseline: ([r, g, b]) => r > b + 50 && r > g + 10,
  truth: ([r, g, b]) => Math.abs(r - b) < 14 && Math.abs(r - g) < 14 && r < 225 && r > 40,
};

const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: [
    '--no-sandbox',
    '--disable-gpu',
    '--use-angle=swiftshader',
    '--enable-unsafe-swiftshader',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
    `--user-data-dir=${join(work, 'profile')}`,
  ],
});

try {
  const glb = join(work, 'pred.glb');
  execFileSync(
    inbetween,
    [
      'predict',
      '--character', join(root, 'fixtures/characters/heavy.glb'),
      '--clip', join(root, 'fixtures/mocap/cmu/006_14.bvh.gz'),
      '--start', '60',
      '--out', glb,
      '--compare',
    ],
    { cwd: root, stdio: ['ignore', 'ignore', 'inherit'] },
  );
  const sidecar = JSON.parse(readFileSync(join(work, 'pred.view.json'), 'utf8'));
  const url = await serve(glb);

  await test('a predict --compare output plays: three figures, gap and penetration marked, scrubbing, proxies', async () => {
    const { page, errors } = await openPage(browser, url);
    assert.equal(await page.evaluate(() => window.viewer.status), 'ready', await page.$eval('#error', (e) => e.textContent));
    assert.equal(await page.evaluate(() => window.viewer.playing), true, 'plays on load');

    // Scrub with the mouse and the keyboard, as a user would: click the timeline near frame 20,
    // then step with the arrow keys to exactly 20.
    const slider = await page.$('#scrub');
    const box = await slider.boundingBox();
    await page.mouse.click(box.x + (box.width * 20) / 39, box.y + box.height / 2);
    for (let i = 0; i < 40; i++) {
      const value = Number(await page.$eval('#scrub', (e) => e.value));
      if (value === 20) break;
      await page.keyboard.press(value < 20 ? 'ArrowRight' : 'ArrowLeft');
    }
    await nextFrames(page);
    assert.equal(await page.$eval('#frame', (e) => e.textContent), 'frame 20 / 39');
    const state = await page.evaluate(() => ({ frame: window.viewer.frame, playing: window.viewer.playing, copies: window.viewer.copies }));
    assert.equal(state.frame, 20);
    assert.equal(state.playing, false, 'scrubbing pauses');
    await nextFrames(page);
    assert.equal(await page.evaluate(() => window.viewer.frame), 20, 'stays at frame 20 once paused');

    const before = await shot(page);
    mkdirSync(dirname(screenshotOut), { recursive: true });
    writeFileSync(`${screenshotOut}.partial`, before.bytes);
    renameSync(`${screenshotOut}.partial`, screenshotOut);

    // Three figures, each in its place and its colour: predict puts the truth at x = -1.2 m and the
    // baseline at +1.2 m, so seen from +z the truth is on the left (from -z, on the right).
    assert.deepEqual(state.copies.map((c) => c.role), ['model', 'truth', 'baseline']);
    const at = Object.fromEntries(state.copies.map((c) => [c.role, c.hips]));
    const side = await page.evaluate(() => window.viewer.cameraSide);
    const [left, right] = side > 0 ? [at.truth, at.baseline] : [at.baseline, at.truth];
    assert.ok(left.x < at.model.x && at.model.x < right.x, `camera side ${side}: ${JSON.stringify(at)}`);
    for (const [role, p] of Object.entries(at)) {
      assert.ok(p.x > 0 && p.x < 1280 && p.y > 0 && p.y < 720, `${role} on screen: ${JSON.stringify(p)}`);
      const around = { x: p.x - 12, y: p.y - 12, width: 25, height: 25 };
      const n = count(before.png, around, HUES[role]);
      assert.ok(n > 200, `${role}: ${n} of 625 pixels around the hips in its colour (${pixel(before.png, p.x, p.y)})`);
      for (const other of Object.keys(HUES).filter((r) => r !== role))
        assert.ok(count(before.png, around, HUES[other]) < n / 4, `${role}'s figure is not drawn in ${other}'s colour`);
    }
    // The labels name the copies.
    assert.deepEqual(await page.$$eval('.label', (els) => els.map((e) => e.textContent)), ['prediction', 'ground-truth', 'baseline']);

    // The gap marker: frames 10..29 of 40 along the timeline, drawn in blue.
    const timeline = await (await page.$('#timeline')).boundingBox();
    const gap = await (await page.$('#gap')).boundingBox();
    assert.ok(Math.abs(gap.x - (timeline.x + (timeline.width * 10) / 40)) < 2, `gap starts at frame 10: ${gap.x}`);
    assert.ok(Math.abs(gap.width - (timeline.width * 20) / 40) < 2, `gap spans 20 frames: ${gap.width}`);
    const blue = count(before.png, gap, ([r, g, b]) => b > r + 25);
    assert.ok(blue > 0.8 * gap.width * gap.height, `gap marker visible: ${blue} blue pixels`);

    // Penetration: one red tick per frame where the hull meter found the prediction inside the body.
    const model = sidecar.copies.find((c) => c.role === 'model');
    const hotFrames = model.penetrating.filter((l) => l.length).length;
    assert.equal(await page.$$eval('#pen .tick', (t) => t.length), hotFrames);
    if (hotFrames > 0) {
      const red = count(before.png, await (await page.$('#pen')).boundingBox(), ([r, g, b]) => r > g + 40 && r > b + 40);
      assert.ok(red > 20, `penetration ticks drawn in red: ${red}`);
    }
    // And on the limb: the limbs the meter names at frame 20 are drawn red on the figure.
    const hotNow = state.copies.find((c) => c.role === 'model').penetrating;
    assert.deepEqual(hotNow, model.penetrating[20]);
    if (hotNow.length) {
      const region = { x: at.model.x - 150, y: at.model.y - 250, width: 300, height: 500 };
      const red = count(before.png, region, ([r, g, b]) => r > 150 && g < 80 && b < 80);
      assert.ok(red > 30, `the penetrating limb (${hotNow}) is marked red: ${red} pixels`);
    }

    // The proxies toggle: the picture changes, and back.
    await page.click('#proxies');
    await nextFrames(page);
    assert.equal(await page.evaluate(() => window.viewer.proxies), true);
    const withProxies = await shot(page);
    let changed = 0;
    for (let i = 0; i < before.png.data.length; i += 4)
      if (Math.abs(before.png.data[i] - withProxies.png.data[i]) + Math.abs(before.png.data[i + 2] - withProxies.png.data[i + 2]) > 30) changed += 1;
    assert.ok(changed > 5000, `proxies drawn: ${changed} pixels changed`);
    await page.click('#proxies');
    // Two animation frames are usually enough for the software renderer to draw the change; on a
    // loaded machine a frame may come late (a first CI run failed here, its rerun passed; with two
    // trainings beside it, five chances were still too few once), so the picture gets up to twenty
    // chances to come back.
    let back = false;
    for (let attempt = 0; attempt < 20 && !back; attempt += 1) {
      await nextFrames(page);
      const after = await shot(page);
      back = before.png.data.every((v, i) => Math.abs(v - after.png.data[i]) < 8);
    }
    assert.ok(back, 'toggling the proxies off restores the picture');

    assert.deepEqual(errors, [], 'no console errors');
    await page.close();
  });

  await test('a GLB without a sidecar (as export-clip writes) plays its copies, with no gap to mark', async () => {
    const bare = join(work, 'bare.glb');
    writeFileSync(bare, readFileSync(glb));
    const { page, errors } = await openPage(browser, await serve(bare));
    assert.equal(await page.evaluate(() => window.viewer.status), 'ready', await page.$eval('#error', (e) => e.textContent));
    const copies = await page.evaluate(() => window.viewer.copies.map((c) => c.label));
    assert.deepEqual(copies, ['prediction', 'ground-truth', 'baseline']);
    assert.equal(await page.$eval('#gap', (e) => e.hidden), true);
    assert.equal(await page.$eval('#proxies', (e) => e.disabled), true);
    assert.match(await page.$eval('#source', (e) => e.textContent), /no sidecar/);
    assert.deepEqual(errors, []);
    await page.close();
  });

  await test('a broken GLB shows an error on the page, not a blank canvas', async () => {
    const broken = join(work, 'broken.glb');
    writeFileSync(broken, 'glTF this is not a binary glTF');
    const { page } = await openPage(browser, await serve(broken));
    assert.equal(await page.evaluate(() => window.viewer.status), 'error');
    const message = await page.$eval('#error', (e) => (e.hidden ? '' : e.textContent));
    assert.match(message, /broken\.glb/);
    assert.match(message, /not a glTF file/);
    await page.close();
  });

  await test('a missing GLB shows an error on the page', async () => {
    const { page } = await openPage(browser, await serve(join(work, 'missing.glb')));
    assert.equal(await page.evaluate(() => window.viewer.status), 'error');
    const message = await page.$eval('#error', (e) => (e.hidden ? '' : e.textContent));
    assert.match(message, /missing\.glb/);
    assert.match(message, /404/);
    await page.close();
  });
} finally {
  await browser.close();
  for (const s of servers) s.kill();
  rmSync(work, { recursive: true, force: true });
}

if (failures) {
  console.log(`${failures} browser test(s) failed`);
  process.exit(1);
}
console.log('browser tests passed');
