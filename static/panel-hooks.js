// kuka-lab's client hooks for viser's panel, run once per page (app/client_hooks.py sends it).
// 1. Keyboard focus in the panel never moves the 3D camera. viser's camera listens for
//    W A S D Q E and the arrows on `document` and skips only INPUT/TEXTAREA/SELECT targets, so
//    a focused slider thumb, button or tab also turned the camera. A keydown that starts on a
//    panel element is stopped on <body>: React (listening on #root, below) has already handled
//    it, so the slider still steps; the camera's listener on `document` (above) never sees it.
//    Keys with the 3D view focused (target: body or the canvas) pass as before; keyup always
//    passes, so a key held in the view and released over the panel is not left "held".
// 2. Text fields in a viser form apply on Enter and on blur, never per keystroke. The submit is
//    sent 80 ms later: viser's client sends GUI messages through one 50 ms throttle that keeps
//    only the newest message, so an immediate submit could overtake (and drop) the field's last
//    value update.
// 3. Labels get the ink colour (viser's grey #868e96 is 3.3:1 on white; WCAG AA asks 4.5:1).
// 4. viser's number box beside each slider is hidden: it shows the slider's raw value (a scale
//    slider's log10 factor, so typing 3 meant ×1000) and, as a browser number input, reads
//    "1,5" as 15. The panel puts its own text field under each slider instead, read by the one
//    number rule of app/numbers.py.
(() => {
  if (window.__kukaLabHooks) return;
  window.__kukaLabHooks = true;
  const CAMERA_KEYS = new Set(["KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE",
                               "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"]);
  const inScene = (el) => !el || el === document.body || el === document.documentElement ||
                          el.tagName === "CANVAS";
  document.body.addEventListener("keydown", (e) => {
    if (CAMERA_KEYS.has(e.code) && !inScene(e.target)) e.stopPropagation();
  });

  const SUBMIT_DELAY_MS = 80;
  const isFormText = (el) => el && el.tagName === "INPUT" && el.type === "text" && el.form;
  const submitLater = (form) => setTimeout(() => { if (form.isConnected) form.requestSubmit(); }, SUBMIT_DELAY_MS);
  document.addEventListener("keydown", (e) => {
    if (e.key === "Enter" && isFormText(e.target)) {
      e.preventDefault();  // no implicit (immediate) submission
      e.target.dataset.klSubmitted = "1";
      submitLater(e.target.form);
    } else if (isFormText(e.target)) {
      delete e.target.dataset.klSubmitted;
    }
  }, true);
  document.addEventListener("focusout", (e) => {
    // Blur applies what was typed since the last Enter (not a field only tabbed through).
    if (isFormText(e.target) && e.target.dataset.klEdited === "1" && e.target.dataset.klSubmitted !== "1") {
      submitLater(e.target.form);
    }
    if (isFormText(e.target)) { delete e.target.dataset.klEdited; delete e.target.dataset.klSubmitted; }
  }, true);
  document.addEventListener("input", (e) => {
    if (isFormText(e.target)) { e.target.dataset.klEdited = "1"; delete e.target.dataset.klSubmitted; }
  }, true);

  const style = document.createElement("style");
  style.textContent = "label { color: #2b2d31 !important; }\n" +
    ".mantine-Slider-root + .mantine-NumberInput-root { display: none !important; }";
  document.head.appendChild(style);
})();
