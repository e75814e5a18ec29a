// Subgroup colours: a group whose name is a colour gets that colour (the paper's magenta, blue, red, green);
// any other name gets a fixed palette entry by index.
const NAMED = {
  magenta: "#d62ad0", blue: "#2f6fed", red: "#e0403a", green: "#24a148", orange: "#f08c00",
  purple: "#7c4ddb", cyan: "#0ea5b7", yellow: "#d4a106", brown: "#8b5a2b", black: "#262626",
  grey: "#7b8190", gray: "#7b8190", pink: "#ec4899", teal: "#0d9488",
};
const PALETTE = ["#d62ad0", "#2f6fed", "#e0403a", "#24a148", "#f08c00", "#7c4ddb", "#0ea5b7", "#8b5a2b"];

export function groupColor(g, names) {
  const name = names && g >= 0 && g < names.length ? String(names[g]).toLowerCase() : "";
  return NAMED[name] || PALETTE[((g % PALETTE.length) + PALETTE.length) % PALETTE.length];
}

export function groupName(g, names) {
  return names && g >= 0 && g < names.length ? String(names[g]) : `group ${g}`;
}

// "#rrggbb" -> "rgba(r, g, b, a)"
export function alpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${a})`;
}
