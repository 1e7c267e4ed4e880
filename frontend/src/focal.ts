// The camera's focal length in the studio: what the kinematic stage used (given, or estimated and how),
// the diagonal field of view it means, and the check of a focal length the user types (settings.focal_px)
// by the server's rule: a diagonal field of view within the schema's x-diagonal-fov-deg (fov = 2 atan(d/2/f)).
// Pure functions: no DOM.
import settingsSchema from '@shared/schemas/settings.schema.json';
import type { Camera } from './generated/result';

/** [narrowest, widest] diagonal field of view, degrees, a given focal length may mean. */
export const FOV_RANGE_DEG = (settingsSchema as any).properties.focal_px['x-diagonal-fov-deg'] as [number, number];

const diagonal = (w: number, h: number) => Math.hypot(w, h);
const deg = (rad: number) => (rad * 180) / Math.PI;
const rad = (d: number) => (d * Math.PI) / 180;

/** Diagonal field of view in degrees of focal length f (pixels) on a w x h image. */
export function fovDeg(f: number, w: number, h: number): number {
  return deg(2 * Math.atan((0.5 * diagonal(w, h)) / f));
}

/** Focal length in pixels of a diagonal field of view `fov` degrees on a w x h image. */
export function focalOfFov(fov: number, w: number, h: number): number {
  return (0.5 * diagonal(w, h)) / Math.tan(rad(0.5 * fov));
}

/** [shortest, longest] focal length in pixels a w x h video may be given (the widest and narrowest view). */
export function focalRange(w: number, h: number): [number, number] {
  return [focalOfFov(FOV_RANGE_DEG[1], w, h), focalOfFov(FOV_RANGE_DEG[0], w, h)];
}

/** "65 to 16818 px": the whole pixels inside the range. */
export function focalRangeText(w: number, h: number): string {
  const [lo, hi] = focalRange(w, h);
  return `${Math.ceil(lo)} to ${Math.floor(hi)} px`;
}

/** A field of view for a message: enough digits that a refused value never reads as a bound (4.9998°, not 5.0°). */
function fovText(fov: number): string {
  let t = fov.toFixed(1);
  for (let d = 2; d <= 4 && FOV_RANGE_DEG.includes(Number(t)); d++) t = fov.toFixed(d);
  return t;
}

const FIELD = 'Focal length (focal_px)';

/** Why focal length `px` cannot be given for a w x h video (null: it can), naming the field. */
export function checkFocal(px: number, w: number, h: number): string | null {
  if (!Number.isFinite(px) || px <= 0) return `${FIELD}: give a positive number of pixels, or use the estimate`;
  const [lo, hi] = focalRange(w, h);
  if (px >= lo && px <= hi) return null;
  return `${FIELD}: ${round(px)} px gives a ${fovText(fovDeg(px, w, h))}° diagonal field of view on this ${w}×${h} video, `
    + `outside ${FOV_RANGE_DEG[0]}°–${FOV_RANGE_DEG[1]}°; give ${focalRangeText(w, h)}`;
}

/** What the user typed in the focal length field: pixels ("1500", "1500 px") or a diagonal field of view
 *  in degrees ("60°", "60 deg"); the focal length in pixels, or a message naming the field. */
export function parseFocal(text: string, w: number, h: number): { px: number } | { error: string } {
  const t = text.trim().toLowerCase();
  if (!t) return { error: `${FIELD}: type the focal length in pixels (or a diagonal field of view such as 60°), or use the estimate` };
  const m = /^([+-]?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)\s*(px|°|deg|degrees?)?$/.exec(t);
  if (!m) return { error: `${FIELD}: "${text.trim()}" is not a number of pixels (e.g. 1500) or degrees (e.g. 60°)` };
  const v = Number(m[1]);
  if (m[2] && m[2] !== 'px') {
    if (!(v >= FOV_RANGE_DEG[0] && v <= FOV_RANGE_DEG[1])) {
      return { error: `${FIELD}: a diagonal field of view of ${v}° is outside ${FOV_RANGE_DEG[0]}°–${FOV_RANGE_DEG[1]}°` };
    }
    return { px: round(focalOfFov(v, w, h)) };
  }
  const error = checkFocal(v, w, h);
  return error ? { error } : { px: v };
}

const METHODS: Record<string, string> = { 'vertical-vanishing-point': 'vertical vanishing point', prior: 'prior' };

/** The camera's focal length as the studio shows it, e.g. "fx 2203 px (estimated: vertical vanishing point,
 *  ±140 px; 53° diagonal FOV)" or "fx 1500 px (given; 46° diagonal FOV)"; with the reason when the prior was used. */
export function focalText(cam: Pick<Camera, 'fx' | 'estimated' | 'focal'>, w: number, h: number): string {
  const fov = `${Math.round(fovDeg(cam.fx, w, h))}° diagonal FOV`;
  let how = 'given';
  if (cam.estimated) {
    const f = cam.focal;
    how = 'estimated';
    if (f) how += `: ${METHODS[f.method] ?? f.method}${f.sd_px != null ? `, ±${Math.round(f.sd_px)} px` : ''}`;
  }
  let out = `fx ${Math.round(cam.fx)} px (${how}; ${fov})`;
  if (cam.estimated && cam.focal?.reason) out += ` — ${cam.focal.reason}`;
  return out;
}

const round = (v: number) => Math.round(v * 10) / 10;
