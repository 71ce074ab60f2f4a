// The study builder: load a protocol file into the editor, jump to a problem's line, and put a
// listed checkpoint into the text. Everything else is plain forms handled by the server.
(() => {
  "use strict";
  const editor = document.getElementById("protocol-yaml");
  if (!editor) return;
  // The text the server rendered: checkpoint edits carry character offsets into exactly this text.
  const rendered = editor.value;

  const file = document.getElementById("protocol-file");
  if (file) {
    file.addEventListener("change", () => {
      const chosen = file.files && file.files[0];
      if (!chosen) return;
      const reader = new FileReader();
      reader.onload = () => { editor.value = String(reader.result).replace(/\r\n/g, "\n"); editor.focus(); };
      reader.readAsText(chosen);
    });
  }

  function selectLine(number) {
    const lines = editor.value.split("\n");
    let start = 0;
    for (let i = 0; i < number - 1 && i < lines.length; i++) start += lines[i].length + 1;
    const end = start + (lines[number - 1] || "").length;
    editor.focus();
    editor.setSelectionRange(start, end);
    const lineHeight = editor.scrollHeight / Math.max(lines.length, 1);
    editor.scrollTop = Math.max(0, (number - 5) * lineHeight);
  }

  document.querySelectorAll(".goto-line").forEach((link) => {
    link.addEventListener("click", (event) => {
      event.preventDefault();
      selectLine(Number(link.dataset.line));
    });
  });

  const result = document.getElementById("pick-result");
  document.querySelectorAll(".use-checkpoint").forEach((button) => {
    button.addEventListener("click", () => {
      if (editor.value !== rendered) {
        result.textContent = "The text changed since this page was made: press Check, then choose again.";
        return;
      }
      const start = Number(button.dataset.start), end = Number(button.dataset.end);
      const name = button.dataset.file;
      const plain = /^[A-Za-z0-9_][A-Za-z0-9_./-]*$/.test(name);
      const quoted = plain ? name : JSON.stringify(name);
      const insert = button.dataset.template.replace("{file}", quoted);
      editor.value = rendered.slice(0, start) + insert + rendered.slice(end);
      document.querySelectorAll(".use-checkpoint").forEach((b) => { b.disabled = true; });
      result.textContent = `Checkpoint set to ${name}; press Check or Preview to validate it.`;
      editor.focus();
      editor.setSelectionRange(start, start + insert.length);
    });
  });
})();
