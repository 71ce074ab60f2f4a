// Adapts how many pixels the scene viewer draws to how long it takes to draw them. The viewer's
// frame is laid out at `scale` times the size of its box along each side and enlarged back to the
// box (CSS transform), so it draws scale² of the pixels. Frame time grows with the pixel count, so
// a frame time above the target shrinks the scale by the square root of the ratio; a frame time
// well below it grows the scale back, up to 1 (full resolution).

export const TARGET_FRAME_MS = 1000 / 15; // aim above the 10 frames/s the participant needs
export const MIN_SCALE = 0.3;
const GROW_BELOW_MS = 1000 / 30;
const GROW_STEP = 1.15;

export function nextScale(scale, frameMs) {
  if (!Number.isFinite(frameMs) || frameMs <= 0) return scale;
  if (frameMs > TARGET_FRAME_MS) return Math.max(MIN_SCALE, scale * Math.sqrt(TARGET_FRAME_MS / frameMs));
  if (frameMs < GROW_BELOW_MS) return Math.min(1, scale * GROW_STEP);
  return scale;
}

export class ViewerResolution {
  /** @param box The element whose CSS variable --viewer-scale sizes the viewer's iframe. */
  constructor(box) {
    this.box = box;
    this.scale = 1;
  }

  /** A frame-time report of the viewer, in [ms] (null when it did not draw continuously). */
  report(frameMs) {
    const scale = Math.round(nextScale(this.scale, frameMs) * 100) / 100;
    if (scale === this.scale) return;
    this.scale = scale;
    this.box.style.setProperty("--viewer-scale", String(scale));
    this.box.dataset.scale = String(scale);
  }

  /** Whether the viewer is already at its smallest resolution. */
  get atMinimum() {
    return this.scale <= MIN_SCALE;
  }
}
