// Installed before the app loads (Playwright's add_init_script): after every animation frame
// the app renders, read the middle row of each panel's canvas, and note where the pure white
// pixels and the pure red pixels lie on it, with how many image decodes are in flight then.
// Read in the frame that drew it (a WebGL canvas keeps its drawing buffer until the frame is
// shown), every frame the user saw is sampled, not the ones a screenshot happens to catch.
// Lichtblick decodes a compressed image with createImageBitmap (asynchronously) and updates
// the annotations at once, so `pending` tells a frame drawn while the next image decodes.
(() => {
  const samples = [];
  let pending = 0;
  const createImageBitmap = window.createImageBitmap.bind(window);
  window.createImageBitmap = (...args) => {
    pending++;
    const promise = createImageBitmap(...args);
    promise.finally(() => pending--);
    return promise;
  };
  const strip = document.createElement("canvas");
  const context = strip.getContext("2d", { willReadFrequently: true });
  const last = {};
  const sample = () => {
    scheduled = false;
    for (const canvas of document.querySelectorAll("canvas")) {
      const box = canvas.closest('[data-testid^="panel-mouseenter-container"]');
      if (!box || canvas.width < 100 || canvas.height < 20) continue;
      const panel = box.getAttribute("data-testid").split(" ").slice(1).join(" ");
      const y = Math.floor(canvas.height / 2);
      strip.width = canvas.width;
      strip.height = 1;
      context.drawImage(canvas, 0, y, canvas.width, 1, 0, 0, canvas.width, 1);
      const row = context.getImageData(0, 0, canvas.width, 1).data;
      // Runs [first, last] of red and of white-or-red (the point is drawn on the block).
      const red = [];
      const block = [];
      for (let x = 0; x < canvas.width; x++) {
        const [r, g, b] = [row[4 * x], row[4 * x + 1], row[4 * x + 2]];
        const isRed = r > 180 && g < 90 && b < 90;
        const isBlock = isRed || (r > 200 && g > 200 && b > 200);
        for (const [runs, on] of [[red, isRed], [block, isBlock]]) {
          const run = runs[runs.length - 1];
          if (on && run && run[1] === x - 1) run[1] = x;
          else if (on) runs.push([x, x]);
        }
      }
      const entry = { panel, t: performance.now(), red, block, pending };
      const key = JSON.stringify([red, block]);
      if (last[panel] === key) continue; // the same picture drawn again
      last[panel] = key;
      samples.push(entry);
    }
  };
  let scheduled = false;
  const requestAnimationFrame = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (callback) =>
    requestAnimationFrame((time) => {
      callback(time);
      if (!scheduled) {
        scheduled = true;
        queueMicrotask(sample);
      }
    });
  window.__mcapfuseRenders = samples;
  window.__mcapfuseDecoding = () => pending;
})();
