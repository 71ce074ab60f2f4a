// Surveys: a slider counts as answered once it has been moved or clicked (clicking it where it
// stands, e.g. at 50, answers it too); every item is required. Answers given so far are kept in
// the browser's storage under the page's step, so a reload does not lose them; a submit clears them.
const form = document.getElementById("survey-form");
const draftKey = `survey-draft:${form.dataset.draftKey}`;

function loadDraft() {
  try {
    return JSON.parse(localStorage.getItem(draftKey) || "{}");
  } catch (err) {
    return {};
  }
}

function saveDraft() {
  const draft = {};
  for (const hidden of form.querySelectorAll('fieldset input[type="hidden"]')) {
    if (hidden.value !== "") draft[hidden.name] = hidden.value;
  }
  for (const radio of form.querySelectorAll('input[type="radio"]:checked')) draft[radio.name] = radio.value;
  try {
    localStorage.setItem(draftKey, JSON.stringify(draft));
  } catch (err) {
    /* storage full or off: the answers stay on the page */
  }
}

const draft = loadDraft();

for (const range of form.querySelectorAll('input[type="range"]')) {
  const item = range.closest(".slider-item");
  const hidden = form.querySelector(`input[type="hidden"][name="${CSS.escape(range.dataset.target)}"]`);
  const output = item.querySelector("output");
  const update = () => {
    hidden.value = range.value;
    output.textContent = range.value;
    range.classList.remove("untouched");
    item.classList.remove("missing");
    saveDraft();
  };
  range.addEventListener("input", update);
  range.addEventListener("change", update);
  range.addEventListener("click", update);
  if (hidden.value === "" && hidden.name in draft) {
    range.value = draft[hidden.name];
    update();
  }
}

for (const radio of form.querySelectorAll('input[type="radio"]')) {
  if (!form.querySelector(`input[type="radio"][name="${CSS.escape(radio.name)}"]:checked`) &&
      draft[radio.name] === radio.value) {
    radio.checked = true;
  }
  radio.addEventListener("change", () => {
    radio.closest("fieldset").classList.remove("missing");
    saveDraft();
  });
}

form.addEventListener("submit", (event) => {
  const missing = [];
  for (const fieldset of form.querySelectorAll("fieldset")) {
    const hidden = fieldset.querySelector('input[type="hidden"]');
    const radios = fieldset.querySelectorAll('input[type="radio"]');
    const answered = hidden ? hidden.value !== "" : [...radios].some((r) => r.checked);
    fieldset.classList.toggle("missing", !answered);
    if (!answered) missing.push(fieldset);
  }
  if (missing.length) {
    event.preventDefault();
    missing[0].scrollIntoView({ behavior: "smooth", block: "center" });
  } else {
    localStorage.removeItem(draftKey);
    form.querySelector('button[type="submit"]').disabled = true;
  }
});
