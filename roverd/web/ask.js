// The rover asks for help (docs/remote.md, "Asking"): the sure / unsure mark beside Decision,
// and the question "Not sure here: show me" with a beep and a vibration where the browser
// allows. A press on the pad answers it (the daemon stores the frame asked about as an `asked`
// case); "Go on" lets the rover's own command stand, naming the newest camera frame this page
// showed, so the daemon records an approval only when the person saw the frame asked about.
// app.js makes one with its `send` and calls `frame`, `shown` and `render`.
(function () {
  "use strict";

  window.RoverAsk = function (send) {
    const $ = (id) => document.getElementById(id);
    const el = { sure: $("sure"), question: $("question"), text: $("question-text"), goOn: $("btn-go-on"),
      asked: $("asked") };
    let notified = null;  // the frame of the question last beeped for
    let coming = -1;      // the camera frame of the JPEG on its way
    let shown = -1;       // the camera frame of the JPEG on the canvas
    let audio = null;

    // Browsers start sound only once the page has had a gesture (the person chose Auto, so it
    // has): the context is made at the first question, not on a tap, since making it takes the
    // page's thread for a moment and a drive button's repeats must keep their time.
    function beep() {
      const Ctx = window.AudioContext || window.webkitAudioContext;
      if (!audio && Ctx) audio = new Ctx();
      if (!audio) return;
      if (audio.state === "suspended") audio.resume().catch(() => {});
      const osc = audio.createOscillator(), gain = audio.createGain();
      osc.frequency.value = 880;
      gain.gain.value = 0.15;
      osc.connect(gain).connect(audio.destination);
      osc.start();
      osc.stop(audio.currentTime + 0.15);
    }

    function notify(question) {
      if (notified === question.frame) return;
      notified = question.frame;
      beep();
      if (navigator.vibrate) navigator.vibrate([150, 80, 150]);
    }

    el.goOn.addEventListener("click", () => { send({ type: "go_on", frame: shown }); });

    return {
      frame(camera) { coming = Number.isInteger(camera) ? camera : -1; },
      shown() { shown = coming; },
      render(status, driving) {
        el.asked.textContent = String((status.coaching || {}).asked || 0);  // cases from questions
        const c = status.confidence;
        el.sure.classList.toggle("hidden", !c);
        if (c) {
          el.sure.dataset.sure = String(!!c.sure);
          el.sure.textContent = c.sure ? "sure" : "unsure";
          el.sure.title = c.signal + " " + (typeof c.value === "number" ? c.value.toFixed(2) : "—") +
            " (asks under " + c.threshold + ")";
        }
        const q = status.mode === "autonomous" ? status.question : null;
        el.question.classList.toggle("hidden", !q);
        if (!q) { notified = null; return; }
        el.text.textContent = "Not sure here: show me (it would go " + q.command + ")";
        el.goOn.disabled = !driving;
        notify(q);
      },
    };
  };
})();
