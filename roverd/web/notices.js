// roverd phone remote: the notices a person is shown, sans-DOM (time a parameter).
// A notice is news when the status's notice_seq moved (the daemon counts what it tells, so the
// same words told again are news again). Each stays at least `minMs` after it came, whatever
// comes after it: the newest always, the older ones beside it until their time is up. The same
// words as the newest only renew its time (a refusal repeated while a button is held is one
// line). app.js renders them; routine lines (a controller swapped in) are never notices.
"use strict";

(function (root) {
  class NoticeBoard {
    constructor(minMs, kept) {
      this.minMs = minMs;  // a notice stays at least this long
      this.kept = kept;    // the most kept at once (the oldest goes first)
      this.notices = [];   // [{text, at}], the newest last
      this.key = null;     // the notice_seq (or the text) last seen
    }

    // Another daemon run (a new socket) numbers its notices afresh; what is shown stays.
    reconnected() { this.key = null; }

    // The status's notice and notice_seq at `now`; returns whether it is news.
    note(seq, text, now) {
      const key = Number.isInteger(seq) ? seq : text;
      if (key === this.key) return false;
      this.key = key;
      if (!text) return false;
      const newest = this.notices[this.notices.length - 1];
      if (newest && newest.text === text) newest.at = now;
      else this.notices.push({ text, at: now });
      while (this.notices.length > this.kept) this.notices.shift();
      return true;
    }

    // The texts shown at `now`, newest first.
    shown(now) {
      const last = this.notices.length - 1;
      return this.notices.filter((n, i) => i === last || now - n.at < this.minMs)
        .map((n) => n.text).reverse();
    }

    // How long from `now` until an older notice's time is up (null: none is waiting).
    nextChange(now) {
      const older = this.notices.slice(0, -1).filter((n) => now - n.at < this.minMs);
      if (!older.length) return null;
      return Math.max(0, Math.min(...older.map((n) => n.at + this.minMs)) - now);
    }
  }

  root.NoticeBoard = NoticeBoard;
})(typeof window !== "undefined" ? window : globalThis);
