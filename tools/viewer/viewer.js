// The report page's 3D view of a model: points in their colours, cameras as frusta, the
// weakest link's two cameras in red; the dense cloud too when there is one. Drag to turn,
// wheel to zoom, right-drag to pan. Data come from the page (base64 arrays, see
// cmapsfm/page/viewer.py); nothing is fetched.
import {
  BufferAttribute, BufferGeometry, Color, LineBasicMaterial, LineSegments,
  PerspectiveCamera, Points, PointsMaterial, Scene, WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

function decode(text, Type) {
  const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
  return new Type(bytes.buffer);
}

// Positions were sent as uint16 steps across the cloud's box: back to floats.
function cloud(part, size) {
  const steps = decode(part.xyz, Uint16Array);
  const xyz = new Float32Array(steps.length);
  for (let i = 0; i < steps.length; i++) {
    const axis = i % 3;
    xyz[i] = part.lo[axis] + (steps[i] / 65535) * (part.hi[axis] - part.lo[axis]);
  }
  // Colours are sRGB bytes, as in the images; three.js wants them linear.
  const rgb = Float32Array.from(decode(part.rgb, Uint8Array), (v) => {
    const c = v / 255;
    return c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4;
  });
  const geometry = new BufferGeometry();
  geometry.setAttribute('position', new BufferAttribute(xyz, 3));
  geometry.setAttribute('color', new BufferAttribute(rgb, 3));
  // A fixed size on screen (pixels), whatever the model's units.
  return new Points(geometry, new PointsMaterial({ size, sizeAttenuation: false,
                                                   vertexColors: true }));
}

function lines(text, colour) {
  const geometry = new BufferGeometry();
  geometry.setAttribute('position', new BufferAttribute(decode(text, Float32Array), 3));
  return new LineSegments(geometry, new LineBasicMaterial({ color: colour }));
}

export function show(canvas, data) {
  const renderer = new WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new Scene();
  scene.background = new Color(0xf4f6f8);
  const extent = data.extent;
  const clouds = {};
  for (const name of Object.keys(data.clouds)) {
    clouds[name] = cloud(data.clouds[name], data.point_size);
    clouds[name].visible = name === data.first;
    scene.add(clouds[name]);
  }
  scene.add(lines(data.cameras, 0x3a6f95));
  if (data.weakest) scene.add(lines(data.weakest, 0xd0202a));

  const camera = new PerspectiveCamera(50, 1, extent * 1e-3, extent * 100);
  camera.position.set(...data.eye);
  const controls = new OrbitControls(camera, canvas);
  controls.target.set(...data.centre);
  controls.update();
  let frames = 0;
  function draw() {
    const width = canvas.clientWidth, height = canvas.clientHeight;
    if (canvas.width !== Math.floor(width * renderer.getPixelRatio())) {
      renderer.setSize(width, height, false);
      camera.aspect = width / height;
      camera.updateProjectionMatrix();
    }
    renderer.render(scene, camera);
    canvas.dataset.frames = String(++frames);
  }
  controls.addEventListener('change', draw);
  window.addEventListener('resize', draw);
  for (const button of document.querySelectorAll('[data-cloud]')) {
    button.addEventListener('click', () => {
      for (const name of Object.keys(clouds)) clouds[name].visible = name === button.dataset.cloud;
      draw();
    });
  }
  draw();
}
