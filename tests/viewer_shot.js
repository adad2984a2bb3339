#!/usr/bin/env node
// Open the 3D Tiles test page in headless Chromium (Debian's /usr/bin/chromium, through
// playwright-core), wait until the page says it is done, save a screenshot and print the
// page's result as JSON.
// Usage: node tests/viewer_shot.js URL OUT.png [WIDTH HEIGHT]
'use strict';

const fs = require('fs');
const os = require('os');
const path = require('path');

if (process.argv.length < 4) {
  process.stderr.write('usage: node viewer_shot.js URL OUT.png [WIDTH HEIGHT]\n');
  process.exit(2);
}
const [url, out] = process.argv.slice(2, 4);
const width = Number(process.argv[4] || 800);
const height = Number(process.argv[5] || 600);
const executablePath = process.env.HEIGHTMESH_CHROMIUM || '/usr/bin/chromium';

(async () => {
  const { chromium } = require('playwright-core');
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'heightmesh-chromium-'));
  const args = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    // WebGL without a GPU: ANGLE on SwiftShader (software rendering)
    '--use-angle=swiftshader', '--enable-unsafe-swiftshader'];
  let context;
  try {
    context = await chromium.launchPersistentContext(profile, {
      executablePath, headless: true, args, viewport: { width, height } });
    const page = context.pages()[0] || await context.newPage();
    const logs = [];
    page.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
    page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
    await page.goto(url);
    await page.waitForFunction(() => window.__done === true, null, { timeout: 120000 });
    const result = await page.evaluate(() => window.__result);
    await page.screenshot({ path: out });
    result.logs = logs;
    process.stdout.write(JSON.stringify(result) + '\n');
  } finally {
    if (context) await context.close();
    fs.rmSync(profile, { recursive: true, force: true });
  }
})().catch((err) => {
  process.stderr.write(`viewer failed: ${err && err.stack ? err.stack : err}\n`);
  process.exit(1);
});
