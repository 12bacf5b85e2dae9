// Opens the live map viewer in headless Chromium (Debian's, driven by playwright-core),
// waits until the run's voxels are drawn, and prints one JSON line: the voxel count the
// page holds, the legend (class name and voxel count) and where the screenshot went.
// Usage: NODE_PATH=<dir holding playwright-core> node viewer.cjs URL SCREENSHOT.png [TIMEOUT_MS]
'use strict';
const { chromium } = require('playwright-core');

async function main() {
  const [url, shot, timeoutArg] = process.argv.slice(2);
  const timeout = Number(timeoutArg || 30000);
  const browser = await chromium.launch({
    executablePath: process.env.SEMLINK_CHROMIUM || '/usr/bin/chromium',
    args: ['--no-sandbox', '--disable-gpu', '--enable-unsafe-swiftshader', '--disable-quic',
      '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  });
  try {
    const page = await browser.newPage({ viewport: { width: 1000, height: 700 } });
    const errors = [];
    page.on('pageerror', (e) => errors.push(String(e)));
    await page.goto(url);
    await page.waitForFunction(() => Number(document.body.dataset.voxels || 0) > 0
      && document.querySelectorAll('#legend .legend-item').length > 0, null, { timeout });
    // A few animation frames after the last update, so the canvas shows it.
    await page.waitForTimeout(800);
    await page.screenshot({ path: shot });
    const legend = await page.$$eval('#legend .legend-item', (items) => items.map((li) => ({
      name: li.querySelector('.name').textContent, voxels: Number(li.dataset.count),
    })));
    const voxels = await page.evaluate(() => Number(document.body.dataset.voxels));
    const webgl = await page.evaluate(() => !!document.createElement('canvas').getContext('webgl2'));
    console.log(JSON.stringify({ voxels, legend, webgl, errors, screenshot: shot }));
  } finally {
    await browser.close();
  }
}

main().catch((e) => {
  console.error(e);
  process.exit(1);
});
