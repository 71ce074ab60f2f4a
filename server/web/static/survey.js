// Surveys: a slider counts as answered only once it has been moved; every item is required.
const form = document.getElementById("survey-form");

for (const range of form.querySelectorAll('input[type="range"]')) {
  const item = range.closest(".slider-item");
  const hidden = form.querySelector(`input[type="hidden"][name="${CSS.escape(range.dataset.target)}"]`);
  const output = item.querySelector("output");
  const update = () => {
    hidden.value = range.value;
    output.textContent = range.value;
    range.classList.remove("untouched");
    item.classList.remove("missing");
  };
  range.addEventListener("input", update);
  range.addEventListener("change", update);
}

for (const radio of form.querySelectorAll('input[type="radio"]')) {
  radio.addEventListener("change", () => radio.closest("fieldset").classList.remove("missing"));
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
    form.querySelector('button[type="submit"]').disabled = true;
  }
});
