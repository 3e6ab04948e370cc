// The gallery's viewers (see tritex/report/viewer.py): GLBs load as they scroll into view and are freed
// when they scroll away, so a page with hundreds of them stays light; the viewers of one row turn
// together; the page falls back to its static pictures where <model-viewer> cannot run.
(function () {
  "use strict";

  const urls = new Map(); // model key -> Blob URL of its GLB, while some viewer shows it
  const requested = new Set(); // model keys whose payload script is on its way
  const shown = new Map(); // model key -> viewers that currently want it

  function viewersOf(key) {
    if (!shown.has(key)) shown.set(key, new Set());
    return shown.get(key);
  }

  // Called by each models/KEY.js payload script.
  window.tritexModel = function (key, base64) {
    requested.delete(key);
    const script = document.getElementById("payload-" + key);
    if (script) script.remove();
    const wanting = viewersOf(key);
    if (wanting.size === 0) return; // scrolled away meanwhile
    const text = atob(base64);
    const bytes = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
    urls.set(key, URL.createObjectURL(new Blob([bytes], { type: "model/gltf-binary" })));
    wanting.forEach(attach);
  };

  function attach(viewer) {
    viewer.dataset.state = "loading";
    viewer.src = urls.get(viewer.dataset.model);
  }

  function show(viewer) {
    const key = viewer.dataset.model;
    viewersOf(key).add(viewer);
    if (urls.has(key)) return attach(viewer);
    if (requested.has(key)) return;
    requested.add(key);
    const script = document.createElement("script");
    script.id = "payload-" + key;
    script.src = viewer.dataset.payload;
    script.onerror = function () {
      requested.delete(key);
      console.error("tritex gallery: cannot read " + viewer.dataset.payload);
    };
    document.head.appendChild(script);
  }

  function hide(viewer) {
    const key = viewer.dataset.model;
    const wanting = viewersOf(key);
    if (!wanting.delete(viewer)) return;
    viewer.src = null; // the viewer drops its model
    viewer.dataset.state = "idle";
    if (wanting.size === 0 && urls.has(key)) {
      URL.revokeObjectURL(urls.get(key));
      urls.delete(key);
    }
  }

  function record(viewer) {
    viewer.addEventListener("load", function () {
      viewer.dataset.state = "loaded";
      viewer.dataset.loads = String(Number(viewer.dataset.loads || 0) + 1);
    });
    viewer.addEventListener("error", function (event) {
      viewer.dataset.state = "error";
      console.error("tritex gallery: " + viewer.dataset.payload + " failed to load: " + JSON.stringify(event.detail));
    });
  }

  // Turning one viewer of a row turns the others to the same angles and field of view.
  function shareOrbit(row) {
    const viewers = Array.from(row.querySelectorAll("model-viewer"));
    viewers.forEach(function (viewer) {
      viewer.addEventListener("camera-change", function (event) {
        if (event.detail.source !== "user-interaction") return;
        const orbit = viewer.getCameraOrbit();
        const fov = viewer.getFieldOfView();
        viewers.forEach(function (other) {
          if (other === viewer) return;
          other.cameraOrbit = orbit.theta + "rad " + orbit.phi + "rad auto";
          other.fieldOfView = fov + "deg";
          other.jumpCameraToGoal();
        });
      });
    });
  }

  function webgl() {
    const canvas = document.createElement("canvas");
    return !!(canvas.getContext("webgl2") || canvas.getContext("webgl"));
  }

  function start() {
    if (!window.customElements || !customElements.get("model-viewer") || !webgl()) {
      document.body.classList.add("static-only");
      return;
    }
    const viewers = document.querySelectorAll("model-viewer[data-model]");
    viewers.forEach(record);
    document.querySelectorAll(".row").forEach(shareOrbit);
    const observer = new IntersectionObserver(function (entries) {
      entries.forEach(function (entry) {
        if (entry.isIntersecting) show(entry.target);
        else hide(entry.target);
      });
    }, { rootMargin: "300px 0px" });
    viewers.forEach(function (viewer) { observer.observe(viewer); });
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
