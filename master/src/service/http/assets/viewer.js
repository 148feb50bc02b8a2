// The 3-D viewer: a stored individual's episode, replayed by the service and loaded as glTF,
// played back with a time slider; its body tree beside it; the .glb to download.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { el, fmt, getJSON, setText } from './app.js';

const id = decodeURIComponent(location.pathname.split('/')[2] ?? '');
const base = `/api/experiments/${encodeURIComponent(id)}/individual`;
const params = new URLSearchParams(location.search);
const error = document.getElementById('error');
const status = document.getElementById('status');
const canvas = document.getElementById('scene');
const slider = document.getElementById('time');
const clock = document.getElementById('clock');
const play = document.getElementById('play');

function showError(message) {
  setText(error, message);
  error.hidden = false;
  setText(status, '');
}

function query(generation, individual) {
  const q = new URLSearchParams();
  if (generation !== null && generation !== undefined) q.set('generation', generation);
  if (individual !== null && individual !== undefined) q.set('individual', individual);
  return q.toString();
}

async function main() {
  const link = document.getElementById('experiment-link');
  link.href = `/experiments/${encodeURIComponent(id)}`;
  setText(link, id);
  const who = await getJSON(`${base}?${query(params.get('generation'), params.get('individual'))}`);
  // From here on the individual is named exactly, so every view shows the same one.
  const exact = query(who.generation, who.index);
  setText(document.getElementById('who'), `generation ${who.generation}, individual ${who.index}`);
  const facts = [
    ['fitness (stored)', fmt(who.fitness, 4)],
    ['status', who.error ? `${who.status}: ${who.error}` : who.status],
    ['modules expressed / in the genome', `${who.expressed_modules} / ${who.genome_modules}`],
    ['stopped early', who.early_stopped ? `yes, at ${fmt(who.stop_time, 2)} s` : 'no'],
    ['parent (previous generation)', who.parent ?? '—'],
  ];
  document.getElementById('facts').replaceChildren(...facts.flatMap(([k, v]) => [el('dt', {}, k), el('dd', {}, v)]));
  document.getElementById('tree').src = `${base}/body.svg?${exact}`;
  const glb = `${base}/episode.glb?${exact}`;
  const download = document.getElementById('download');
  download.href = glb;
  download.setAttribute('download', `${id}-g${who.generation}-i${who.index}.glb`);

  const response = await fetch(glb);
  if (!response.ok) {
    const data = await response.json().catch(() => ({}));
    throw new Error(data.error ?? `the replay failed (HTTP ${response.status})`);
  }
  const reproduced = response.headers.get('x-modbots-reproduced') === 'true';
  const buffer = await response.arrayBuffer();
  const gltf = await new GLTFLoader().parseAsync(buffer, '');
  show(gltf);
  setText(status, reproduced
    ? 'Replayed in the service: the same result as stored, bit for bit.'
    : 'WARNING: the replay did not reproduce the stored result; this store or build cannot be trusted for it.');
  if (!reproduced) status.classList.add('error');
}

function show(gltf) {
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  renderer.setSize(canvas.clientWidth, canvas.clientHeight, false);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xdfe6ee);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.position.set(5, 10, 7);
  scene.add(sun);
  scene.add(gltf.scene);
  // three.js writes node names with '_' for spaces.
  const root = gltf.scene.getObjectByName('root_proximal') ?? gltf.scene.getObjectByName('root proximal') ?? gltf.scene;
  canvas.dataset.followed = root.name;

  const camera = new THREE.PerspectiveCamera(45, canvas.clientWidth / canvas.clientHeight, 0.05, 500);
  const controls = new OrbitControls(camera, canvas);
  const start = new THREE.Vector3();
  root.getWorldPosition(start);
  camera.position.copy(start).add(new THREE.Vector3(4.5, 3.5, 6));
  controls.target.copy(start);
  controls.update();

  const mixer = new THREE.AnimationMixer(gltf.scene);
  const clip = gltf.animations[0];
  const duration = clip ? clip.duration : 0;
  if (clip) mixer.clipAction(clip).play();
  slider.max = String(duration);
  let t = 0;
  let playing = true;
  let last = performance.now();
  const followed = new THREE.Vector3();
  const previous = start.clone();

  play.addEventListener('click', () => {
    playing = !playing;
    setText(play, playing ? 'Pause' : 'Play');
  });
  slider.addEventListener('input', () => {
    t = Number(slider.value);
    if (playing) { playing = false; setText(play, 'Play'); }
  });

  function frame(now) {
    const dt = Math.min((now - last) / 1000, 0.1);
    last = now;
    if (playing && duration > 0) {
      t = (t + dt) % duration;
      slider.value = String(t);
    }
    mixer.setTime(t);
    // The camera follows the robot's root body.
    root.getWorldPosition(followed);
    camera.position.add(followed.clone().sub(previous));
    controls.target.add(followed.clone().sub(previous));
    previous.copy(followed);
    controls.update();
    setText(clock, `${t.toFixed(2)} s`);
    renderer.render(scene, camera);
    canvas.dataset.ready = 'true';
    requestAnimationFrame(frame);
  }
  requestAnimationFrame(frame);
}

main().catch((e) => showError(e.message));
