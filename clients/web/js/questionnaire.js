// The short questionnaire after a phase (the paper's: engagement, haptic realism, cooperation
// difficulty, cooperation realism), each 1–5. Native radio groups styled as five huge buttons:
// Tab moves between questions, arrow keys choose within one, Enter submits.
//
// Solo phases ask only the first two questions and the request body omits the two cooperation
// keys (there was no partner to cooperate with).

export const QUESTIONS = [
  { key: "engagement", text: "How much did you enjoy this game?", low: "Not at all", high: "Very much" },
  { key: "haptic_realism", text: "How real did the box feel in your hand?", low: "Not real", high: "Very real" },
  { key: "cooperation_difficulty", text: "How hard was it to work with your partner?", low: "Very easy", high: "Very hard", coop: true },
  { key: "cooperation_realism", text: "How much did it feel like your partner was really there?", low: "Not at all", high: "Very much", coop: true },
];

/** The request body for POST /api/questionnaire. */
export function questionnaireBody(phase, answers, solo) {
  const body = { phase };
  for (const q of QUESTIONS) {
    if (solo && q.coop) continue;
    body[q.key] = answers[q.key];
  }
  return body;
}

function el(tag, attrs = {}, text = null) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  return e;
}

export class Questionnaire {
  /**
   * @param {HTMLElement} root  the dialog section (#quest)
   * @param {(body: object) => Promise<void>} submit  posts the answers; throws with a message
   * @param {() => void} onDone  called after "Thank you"
   */
  constructor(root, submit, onDone) {
    this.root = root;
    this.form = root.querySelector("#quest-form");
    this.list = root.querySelector("#quest-questions");
    this.error = root.querySelector("#quest-error");
    this.button = root.querySelector("#quest-submit");
    this.thanks = root.querySelector("#quest-thanks");
    this.submitFn = submit;
    this.onDone = onDone;
    this.phase = null;
    this.solo = false;
    this.busy = false;
    // Each show() is a new questionnaire: a "Thank you" timer of an earlier one must not hide
    // it (it would vanish unanswered).
    this.shown = 0;
    this.thanking = false;
    // Questions below the fold get a cue that goes once the patient has scrolled to the end.
    this.more = root.querySelector("#quest-more");
    root.addEventListener("scroll", () => this.cueMore());
    window.addEventListener("resize", () => this.cueMore());
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this._submit();
    });
  }

  get open() {
    return !this.root.hidden;
  }

  /** Ask about ``phase`` (its name on the wire); ``title`` names it for the patient. */
  show(phase, solo, title = null) {
    this.shown += 1;
    this.thanking = false;
    this.phase = phase;
    this.solo = solo;
    this.busy = false;
    this.root.querySelector("#quest-title").textContent = title ? `${title}: how was it?` : "How was it?";
    this.list.replaceChildren();
    this.error.textContent = "";
    this.button.disabled = false;
    const qs = QUESTIONS.filter((q) => !(solo && q.coop));
    qs.forEach((q, n) => {
      const fs = el("fieldset", { class: "question", "data-key": q.key });
      const legend = el("legend", { id: `q-${q.key}` }, `${n + 1}. ${q.text}`);
      fs.append(legend);
      const row = el("div", { class: "choices", role: "radiogroup", "aria-labelledby": `q-${q.key}` });
      for (let v = 1; v <= 5; v += 1) {
        const id = `q-${q.key}-${v}`;
        const input = el("input", { type: "radio", name: q.key, value: String(v), id, class: "choice-input" });
        const hint = v === 1 ? q.low : v === 5 ? q.high : "";
        const label = el("label", { for: id, class: "choice" });
        label.append(el("span", { class: "choice-num" }, String(v)));
        if (hint) label.append(el("span", { class: "choice-hint" }, hint));
        row.append(input, label);
      }
      fs.append(row);
      this.list.append(fs);
    });
    this.form.hidden = false;
    this.thanks.hidden = true;
    this.root.hidden = false;
    document.body.classList.add("quest-open");
    this.root.querySelector("#quest-intro").textContent =
      `Choose one answer for each of the ${qs.length} questions: 1 is the least, 5 the most.`;
    this.root.scrollTop = 0;
    this.cueMore();
    const first = this.root.querySelector("h1");
    first.setAttribute("tabindex", "-1");
    first.focus();
  }

  cueMore() {
    if (!this.more || this.root.hidden) return;
    const below = this.root.scrollHeight - this.root.clientHeight - this.root.scrollTop;
    this.more.hidden = below <= 4;
  }

  hide() {
    this.shown += 1;                   // a pending "Thank you" timer is now stale
    this.thanking = false;
    this.root.hidden = true;
    document.body.classList.remove("quest-open");
  }

  answers() {
    const out = {};
    for (const q of QUESTIONS) {
      const checked = this.form.querySelector(`input[name="${q.key}"]:checked`);
      out[q.key] = checked ? Number(checked.value) : null;
    }
    return out;
  }

  async _submit() {
    if (this.busy) return;
    const answers = this.answers();
    const missing = QUESTIONS.filter((q) => !(this.solo && q.coop) && answers[q.key] === null);
    if (missing.length) {
      this.error.textContent = `Please answer question${missing.length > 1 ? "s" : ""} `
        + missing.map((q) => QUESTIONS.filter((x) => !(this.solo && x.coop)).indexOf(q) + 1).join(", ")
        + ".";
      this.form.querySelector(`input[name="${missing[0].key}"]`).focus();
      return;
    }
    this.busy = true;
    this.button.disabled = true;
    this.error.textContent = "";
    const which = this.shown;
    try {
      await this.submitFn(questionnaireBody(this.phase, answers, this.solo));
    } catch (exc) {
      this.busy = false;
      this.button.disabled = false;
      this.error.textContent = `Sorry, that did not save (${exc.message}). Please press Submit again.`;
      return;
    }
    this.busy = false;                 // sent; "Thank you" (thanking) holds the screen now
    if (which !== this.shown) return;  // another questionnaire was shown meanwhile
    this.form.hidden = true;
    this.thanks.hidden = false;
    this.thanking = true;
    this.root.querySelector("#thanks-title").focus();
    setTimeout(() => {
      if (which !== this.shown) return;
      this.thanking = false;
      this.hide();
      if (this.onDone) this.onDone();
    }, 2500);
  }
}
