// Colours: the Okabe–Ito palette, distinguishable with the common colour-vision deficiencies.
// The five labels and the model's three classes use different colours, so a prediction is
// never mistaken for a label. Non-contact is a mid grey, drawn stronger than the others,
// on a white plot background.

export const LABELS = ["non_contact", "intentional_link5", "intentional_link6", "incidental_link5", "incidental_link6"];
export const LABEL_COLORS = {
  non_contact: "#999999",
  intentional_link5: "#0072B2",
  intentional_link6: "#56B4E9",
  incidental_link5: "#E69F00",
  incidental_link6: "#D55E00",
};
export const LABEL_OPACITY = { non_contact: 0.35 };  // the rest: 0.25
export const CLASS_COLORS = { non_contact: "#DDDDDD", intentional: "#009E73", collision: "#CC79A7" };
export const OTHER_CLASS = "#000000";  // a class name this UI does not know (a 5-class model)
export const classColor = (name) => CLASS_COLORS[name] || LABEL_COLORS[name] || OTHER_CLASS;
