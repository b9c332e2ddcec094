// Load a qpwbc HTML animation in headless Chromium and report what a person would see.
//
//   node snapshot.mjs CHROMIUM PAGE.html OUT_DIR PLAN.json
//
// PLAN.json: {"times": [t0, t1, ...], "points": [[x, y, z], ...]} (meshcat's world, z up, m).
// Prints one JSON object: console and page errors, requests that left the file (network), load
// time [ms] from navigation until the page says it is ready, the animation's duration,
// a screenshot per time (OUT_DIR/t<i>.png) with the robots shown and one with them hidden
// (OUT_DIR/hidden.png), and each point projected to pixels by the page's camera.
import { chromium } from "playwright-core";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { pathToFileURL } from "node:url";

const [executablePath, page_file, out_dir, plan_file] = process.argv.slice(2);
const plan = JSON.parse(readFileSync(plan_file, "utf8"));
const profile = mkdtempSync(join(tmpdir(), "qpwbc-chromium-"));
const context = await chromium.launchPersistentContext(profile, {
  executablePath,
  headless: true,
  viewport: { width: 1000, height: 700 },
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--no-first-run", "--disable-sync"],
});
const errors = [], network = [];
try {
  const page = context.pages()[0] || await context.newPage();
  page.on("console", message => { if (message.type() === "error") errors.push(message.text()); });
  page.on("pageerror", error => errors.push(String(error)));
  page.on("request", request => { if (!/^(file|data|blob):/.test(request.url())) network.push(request.url()); });
  const start = Date.now();
  await page.goto(pathToFileURL(page_file).href);
  await page.waitForFunction(() => window.qpwbc && window.qpwbc.ready, null, { timeout: 120000 });
  const load_ms = Date.now() - start;
  const settle = () => page.evaluate(() => new Promise(done =>
    requestAnimationFrame(() => requestAnimationFrame(done))));
  const shots = [], pixels = [];
  for (const [i, t] of plan.times.entries()) {
    await page.evaluate(time => window.qpwbc.seek(time), t);
    await settle();
    shots.push(join(out_dir, `t${i}.png`));
    await page.screenshot({ path: shots[i] });
  }
  await page.evaluate(() => { viewer.scene_tree.find(["meshcat"]).object.visible = false; viewer.set_dirty(); });
  await settle();
  await page.screenshot({ path: join(out_dir, "hidden.png") });
  for (const p of plan.points) {
    pixels.push(await page.evaluate(([x, y, z]) => {
      // meshcat's world is z up: the scene node turns it into three.js's y-up world
      const v = new MeshCat.THREE.Vector3(x, y, z).applyMatrix4(viewer.scene.matrixWorld).project(viewer.camera);
      const canvas = viewer.renderer.domElement;
      return [(v.x + 1) / 2 * canvas.clientWidth, (1 - v.y) / 2 * canvas.clientHeight];
    }, p));
  }
  const duration = await page.evaluate(() => window.qpwbc.duration);
  console.log(JSON.stringify({ errors, network, load_ms, duration, shots, hidden: join(out_dir, "hidden.png"), pixels }));
} finally {
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}
