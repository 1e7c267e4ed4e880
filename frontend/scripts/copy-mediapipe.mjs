// Copies the @mediapipe/pose runtime (script, wasm, model, graph) into dist/mediapipe/ so that the
// studio's own server serves it under the studio's base path; nothing is fetched from a CDN.
// Only model_complexity=1 ("full") is copied; the lite and heavy models are left out.
import { copyFileSync, mkdirSync, statSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const src = join(here, '..', 'node_modules', '@mediapipe', 'pose');
const dst = join(here, '..', 'dist', 'mediapipe');
export const FILES = [
  'pose.js',
  'pose_web.binarypb',
  'pose_landmark_full.tflite',
  'pose_solution_packed_assets.data',
  'pose_solution_packed_assets_loader.js',
  'pose_solution_simd_wasm_bin.js',
  'pose_solution_simd_wasm_bin.wasm',
  'pose_solution_simd_wasm_bin.data',
  'pose_solution_wasm_bin.js',
  'pose_solution_wasm_bin.wasm',
];
mkdirSync(dst, { recursive: true });
let total = 0;
for (const f of FILES) {
  copyFileSync(join(src, f), join(dst, f));
  total += statSync(join(dst, f)).size;
}
console.log(`copied ${FILES.length} MediaPipe files (${(total / 2 ** 20).toFixed(1)} MiB) to dist/mediapipe/`);
