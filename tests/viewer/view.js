// Load a 3D Tiles tileset with 3d-tiles-renderer, render it until every tile it wants
// is loaded, and leave the outcome in window.__result for the test driver.
//
// cfg (JSON in ?cfg=): tileset (URL of tileset.json), group (16 numbers, column-major:
// the matrix that takes ECEF to the scene's east-north-up frame), eye and target
// (scene coordinates, z up), width, height, fov (degrees), errorTarget (pixels),
// probes ([[x, y, z], ...]: points of the raster, in scene coordinates, to raycast),
// marks ([[x, y, z], ...]: points to project to the screenshot's pixels).
import * as THREE from 'three';
import { TilesRenderer } from '3d-tiles-renderer/three';

const cfg = JSON.parse(new URLSearchParams(location.search).get('cfg'));
const LEVEL_COLOURS = [0x6fae5a, 0xd9a441, 0x5b8fd1, 0xb565c4, 0x60c0b8, 0xc45f5f];
const errors = [];
window.addEventListener('error', (e) => errors.push(String(e.message || e)));

const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(cfg.width, cfg.height);
document.body.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0xff00ff);  // anything magenta inside the terrain is a crack
scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.2));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(-0.5, 0.6, 1.0);
scene.add(sun);

const camera = new THREE.PerspectiveCamera(cfg.fov || 50, cfg.width / cfg.height, 1, 1e7);
camera.up.set(0, 0, 1);
camera.position.fromArray(cfg.eye);
camera.lookAt(new THREE.Vector3().fromArray(cfg.target));
camera.updateMatrixWorld();

const tiles = new TilesRenderer(cfg.tileset);
tiles.errorTarget = cfg.errorTarget || 16;
tiles.setCamera(camera);
tiles.setResolutionFromRenderer(camera, renderer);
tiles.group.matrixAutoUpdate = false;
tiles.group.matrix.fromArray(cfg.group);
tiles.group.updateMatrixWorld(true);
scene.add(tiles.group);

const meshNames = new Set();
tiles.addEventListener('load-model', ({ scene: model, tile }) => {
  const level = tile.extras ? tile.extras.level : 0;
  const material = new THREE.MeshLambertMaterial({
    color: LEVEL_COLOURS[level % LEVEL_COLOURS.length], side: THREE.DoubleSide });
  model.traverse((o) => {
    if (o.isMesh) { meshNames.add(o.name); o.material = material; }
  });
});

function probe() {
  const ray = new THREE.Raycaster();
  const down = new THREE.Vector3(0, 0, -1);
  return (cfg.probes || []).map(([x, y, z]) => {
    ray.set(new THREE.Vector3(x, y, z + 5000), down);
    const hit = ray.intersectObject(tiles.group, true).find((h) => h.object.name !== 'skirt');
    return hit ? { z: hit.point.z, expected: z, mesh: hit.object.name } : { z: null, expected: z };
  });
}

function project() {
  return (cfg.marks || []).map((p) => {
    const v = new THREE.Vector3().fromArray(p).project(camera);
    return [(v.x + 1) / 2 * cfg.width, (1 - v.y) / 2 * cfg.height];
  });
}

let stable = 0;
let last = '';
let frames = 0;
const started = performance.now();
function frame() {
  frames++;
  camera.updateMatrixWorld();
  tiles.update();
  renderer.render(scene, camera);
  const visible = [...tiles.visibleTiles].map((t) => (t.extras ? [t.extras.level, t.extras.ty, t.extras.tx] : null));
  const state = JSON.stringify(visible.sort()) + tiles.loadProgress;
  // done when nothing is loading and something is shown: before the root tileset.json
  // arrives (slow on a loaded machine) the progress reads 1 over an empty scene
  const ready = tiles.loadProgress === 1 && visible.length > 0 && meshNames.size > 0;
  stable = state === last && ready ? stable + 1 : 0;
  last = state;
  const timedOut = performance.now() - started > (cfg.timeout || 60000);
  if ((stable >= 20 && frames > 30) || timedOut) {
    window.__result = {
      visible, timedOut, frames, errors, loadProgress: tiles.loadProgress,
      meshNames: [...meshNames].sort(), probes: probe(), marks: project(),
    };
    renderer.render(scene, camera);
    window.__done = true;
    return;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
