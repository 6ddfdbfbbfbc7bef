// Clarify web page: plain JavaScript, no framework, nothing fetched from outside the service.
//
// Every piece of text that comes from the server (object names, labels, questions, chat) is put
// into the page with textContent or createTextNode, never as markup, so a question that contains
// "<script>" shows those characters instead of running them.
"use strict";

(() => {
  const API = "/v1";
  const FALLBACK_DOMAINS = ["dishwasher", "pantry", "laundry", "dishwasher-all-trees"];
  const SVG_NS = "http://www.w3.org/2000/svg";
  const DRAG_TYPE = "application/x-clarify-object";
  // The picker's entry for a pasted or loaded domain; no domain name can contain a colon.
  const OWN_DOMAIN = ":own";

  const state = {
    session: null, // the last Session the service returned
    busy: false,
    dragging: null, // name of the object being dragged
    lastQuestionId: null, // the pending question already shown in the chat
  };

  const $ = (id) => document.getElementById(id);

  // ---- DOM helpers (text only) -------------------------------------------------------------

  function el(tag, attrs = {}, children = []) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs)) {
      if (value === undefined || value === null || value === false) continue;
      if (key === "text") node.textContent = String(value);
      else if (key === "className") node.className = value;
      else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
      else node.setAttribute(key, value === true ? "" : String(value));
    }
    for (const child of children) {
      node.append(typeof child === "string" ? document.createTextNode(child) : child);
    }
    return node;
  }

  function svg(tag, attrs = {}) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [key, value] of Object.entries(attrs)) {
      if (key === "text") node.textContent = String(value);
      else node.setAttribute(key, String(value));
    }
    return node;
  }

  function clear(node) {
    node.replaceChildren();
  }

  // ---- talking to the service --------------------------------------------------------------

  class ApiError extends Error {
    constructor(status, detail) {
      super(detail);
      this.status = status;
    }
  }

  async function api(method, path, body) {
    const init = { method, headers: { Accept: "application/json" } };
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const response = await fetch(path, init);
    if (response.status === 204) return null;
    let data = null;
    try {
      data = await response.json();
    } catch {
      data = null;
    }
    if (!response.ok) {
      let detail = data && data.detail !== undefined ? data.detail : response.statusText;
      if (typeof detail !== "string") detail = JSON.stringify(detail);
      throw new ApiError(response.status, detail);
    }
    return data;
  }

  function showStatus(text) {
    const status = $("status");
    status.textContent = text || "";
    status.hidden = !text;
  }

  function setBusy(busy) {
    state.busy = busy;
    $("layout").setAttribute("aria-busy", busy ? "true" : "false");
    document.body.classList.toggle("busy", busy);
    renderControls();
  }

  // Run one request that changes the session; the reply carries the whole session. `said` is
  // the person's bubble for it: if the service refuses the request, the bubble is marked as
  // not taken, so the log never shows a refused message as sent.
  async function act(method, path, body, said = null) {
    if (state.busy) return null;
    setBusy(true);
    showStatus("");
    try {
      const reply = await api(method, path, body);
      if (reply && reply.session) {
        for (const message of reply.messages || []) addRobotMessage(message);
        applySession(reply.session);
      }
      return reply;
    } catch (error) {
      const detail = error instanceof ApiError ? error.message : "the service did not answer";
      showStatus(`Could not do that: ${detail}`);
      if (said) markRefused(said, error instanceof ApiError ? `Not taken: ${detail}` : `Not sent: ${detail}`);
      else addMessage("error", `Could not do that: ${detail}`);
      return null;
    } finally {
      setBusy(false);
    }
  }

  function markRefused(item, note) {
    item.classList.add("refused");
    item.dataset.refused = "true";
    item.append(el("span", { className: "note", "data-testid": "refused-note", text: note }));
  }

  // ---- session picker ----------------------------------------------------------------------

  async function loadDomains() {
    let names = FALLBACK_DOMAINS;
    try {
      const listed = await api("GET", `${API}/domains`);
      const parsed = (Array.isArray(listed) ? listed : listed && listed.domains) || [];
      const fromServer = parsed
        .map((item) => (typeof item === "string" ? item : item && item.name))
        .filter((name) => typeof name === "string");
      if (fromServer.length) names = fromServer;
    } catch {
      // An older service without the listing: the built-in domains are always there.
    }
    const select = $("domain-select");
    clear(select);
    for (const name of names) select.append(el("option", { value: name, text: name }));
    select.append(el("option", { value: OWN_DOMAIN, text: "your own domain\u2026" }));
  }

  // ---- a domain of the person's own ----------------------------------------------------------

  function showOwnDomain() {
    const own = $("domain-select").value === OWN_DOMAIN;
    $("own-domain").hidden = !own;
    if (!own) showOwnDomainError("");
  }

  function showOwnDomainError(text) {
    const box = $("own-domain-error");
    box.textContent = text || "";
    box.hidden = !text;
  }

  async function loadOwnDomainFile() {
    const input = $("own-domain-file");
    const file = input.files && input.files[0];
    if (!file) return;
    try {
      $("own-domain-text").value = await file.text();
      showOwnDomainError("");
    } catch {
      showOwnDomainError(`Could not read ${file.name}.`);
    }
    input.value = ""; // loading the same file again reads it again
  }

  // The request's domain: a listed name, or the pasted object (null, with the error shown, when
  // the text is not JSON; the service checks the rest and its loader's error is shown).
  function chosenDomain() {
    const value = $("domain-select").value;
    if (value !== OWN_DOMAIN) return value;
    const text = $("own-domain-text").value.trim();
    if (!text) {
      showOwnDomainError("Paste a domain file or load one first.");
      return null;
    }
    try {
      return JSON.parse(text);
    } catch (error) {
      showOwnDomainError(`That is not valid JSON: ${error.message}`);
      return null;
    }
  }

  async function newSession(event) {
    if (event) event.preventDefault();
    if (state.busy) return;
    const own = $("domain-select").value === OWN_DOMAIN;
    const domain = chosenDomain();
    if (domain === null) return;
    setBusy(true);
    showStatus("");
    if (own) showOwnDomainError("");
    try {
      // The reply is a turn ({messages, session}); a bare Session is accepted too.
      const reply = await api("POST", `${API}/sessions`, { domain });
      const session = reply && reply.session ? reply.session : reply;
      startConversation(session, false, (reply && reply.messages) || []);
    } catch (error) {
      const detail = error instanceof ApiError ? error.message : "the service did not answer";
      if (own) showOwnDomainError(`The service refused this domain: ${detail}`);
      showStatus(`Could not start a session: ${detail}`);
    } finally {
      setBusy(false);
    }
  }

  async function resumeSession(id) {
    setBusy(true);
    try {
      const path = `${API}/sessions/${encodeURIComponent(id)}`;
      const session = await api("GET", path);
      let events = [];
      try {
        events = await api("GET", `${path}/events`);
      } catch {
        events = []; // the picture is still right without the history
      }
      startConversation(session, true, [], Array.isArray(events) ? events : []);
    } catch (error) {
      const detail = error instanceof ApiError ? error.message : "the service did not answer";
      showStatus(`Could not resume session ${id}: ${detail}`);
    } finally {
      setBusy(false);
    }
  }

  function startConversation(session, resumed = false, messages = [], events = []) {
    clear($("chat-log"));
    state.lastQuestionId = null;
    state.session = null;
    const url = new URL(window.location.href);
    url.searchParams.set("session", session.id);
    window.history.replaceState(null, "", url);
    const domain = session.domain || {};
    const select = $("domain-select");
    if ([...select.options].some((option) => option.value === domain.name)) {
      select.value = domain.name;
      showOwnDomain();
    }
    const count = (domain.objects || []).length;
    addMessage(
      "info",
      resumed
        ? `Resumed a ${domain.name} session: ${Object.keys(session.placements || {}).length} of ${count} objects placed.`
        : `New ${domain.name} session with ${count} objects. Drag an object to correct me.`,
    );
    for (const event of events) replayEvent(session, event);
    for (const message of messages) addRobotMessage(message);
    applySession(session);
  }

  // The chat of a resumed session, rebuilt from its event log.
  function replayEvent(session, event) {
    const payload = (event && event.payload) || {};
    const object = typeof payload.object === "string" ? payload.object : "";
    const said = typeof payload.text === "string" && payload.text ? payload.text : null;
    switch (event.type) {
      case "proposed":
        // What the robot said, as stored (older logs have no text: worded as the robot does).
        addMessage("robot proposal", said || proposalText(session, object, payload.location), { object });
        break;
      case "accepted":
        addMessage("person", said || acceptText(session, object, payload.location));
        break;
      case "corrected":
        addMessage("person", said || correctionText(session, object, payload.human));
        break;
      case "asked":
        if (typeof payload.text === "string") {
          const question = payload.question || {};
          addMessage("robot question", payload.text, { object: question.object, questionId: event.seq });
          state.lastQuestionId = event.seq;
        }
        break;
      case "answered":
        addMessage("person", said || answerText(session, payload.structured));
        break;
      case "said":
        if (said) addMessage("person", said);
        break;
      default:
        break;
    }
  }

  // The same wording as the robot's own replies, with each place's phrase ("in the whites basket").
  function proposalText(session, object, locationId) {
    return `I'll put the ${object} ${phraseOf(session, locationId)}. Is that right?`;
  }

  function acceptText(session, object, locationId) {
    return `Yes, the ${object} goes ${phraseOf(session, locationId)}.`;
  }

  function correctionText(session, object, locationId) {
    return `No, put the ${object} ${phraseOf(session, locationId)}.`;
  }

  function answerText(session, value) {
    if (Array.isArray(value)) {
      return value.length ? `The ${value.join(" and the ")}.` : "None of them.";
    }
    if (typeof value === "string") {
      return locations(session).some((loc) => loc.id === value) ? labelOf(session, value) : value;
    }
    return "(answered)";
  }

  // ---- the whole page from one Session -----------------------------------------------------

  function applySession(session) {
    const previous = state.session;
    state.session = session;
    $("session-id").textContent = session ? `session ${session.id.slice(0, 8)}` : "";
    $("session-id").title = session ? session.id : "";
    $("session-domain").textContent =
      session && session.domain ? `Domain: ${session.domain.name}` : "";
    renderGrid(session);
    renderQueue(session);
    renderProposal(session, previous);
    renderQuickReplies(session);
    renderBelief(session.belief);
    renderControls();
    scrollChat();
  }

  function scrollChat() {
    const log = $("chat-log");
    log.scrollTop = log.scrollHeight;
    window.requestAnimationFrame(() => {
      log.scrollTop = log.scrollHeight;
    });
  }

  function locations(session) {
    return (session && session.domain && session.domain.locations) || [];
  }

  function labelOf(session, locationId) {
    const found = locations(session).find((loc) => loc.id === locationId);
    return found ? found.label : locationId;
  }

  // How the robot says an object is at a place: the service sends each location's phrase.
  function phraseOf(session, locationId) {
    const found = locations(session).find((loc) => loc.id === locationId);
    if (found && typeof found.in === "string" && found.in) return found.in;
    return `on the ${found ? found.label : locationId}`;
  }

  function canGiveFeedback(session) {
    return Boolean(session && session.proposal && !session.pending_question && !session.done);
  }

  // Objects already placed can be moved too (a late correction), unless a question is pending.
  function canMovePlaced(session) {
    return Boolean(session && !session.pending_question);
  }

  function renderGrid(session) {
    const grid = $("grid");
    clear(grid);
    const locs = locations(session);
    $("scene-hint").textContent = locs.length
      ? canGiveFeedback(session)
        ? "Drag the highlighted object to where it should go, or press \u201cLooks good\u201d."
        : session.pending_question
          ? "Answer the robot's question to go on."
          : session.done
            ? "Everything is put away."
            : ""
      : "Start a session to see the locations.";
    const placed = {};
    for (const [name, loc] of Object.entries(session.placements || {})) {
      (placed[loc] = placed[loc] || []).push(name);
    }
    const proposal = session.proposal;
    const feedback = canGiveFeedback(session);
    const movable = canMovePlaced(session);
    const predictive =
      (session.belief && session.belief.predictive && proposal &&
        session.belief.predictive[proposal.object]) || null;
    for (const loc of locs) {
      const chips = el("ul", { className: "chips", "aria-label": `Objects in ${loc.label}` });
      for (const name of placed[loc.id] || []) {
        chips.append(el("li", {}, [chip(name, movable ? "placed" : "fixed")]));
      }
      const isProposed = Boolean(proposal && proposal.location === loc.id);
      if (isProposed) {
        chips.append(el("li", {}, [chip(proposal.object, feedback ? "proposed" : "waiting")]));
      }
      const head = el("div", { className: "cell-head" }, [
        el("span", { className: "cell-label", text: loc.label }),
        el("span", { className: "cell-id", text: loc.id }),
      ]);
      if (predictive && predictive[loc.id] !== undefined) {
        head.append(
          el("span", {
            className: "cell-p",
            "data-testid": `chance-${loc.id}`,
            title: `Chance that the ${proposal.object} goes here`,
            text: `${Math.round(predictive[loc.id] * 100)}%`,
          }),
        );
      }
      const cell = el(
        "div",
        {
          className: `cell${isProposed ? " proposed" : ""}`,
          "data-testid": `cell-${loc.id}`,
          "data-location": loc.id,
          role: "group",
          "aria-label": loc.label,
        },
        [head, chips],
      );
      if (feedback) {
        // A keyboard route to what dragging the proposed object does.
        cell.append(
          el("button", {
            type: "button",
            className: "move-here",
            "data-testid": `move-${loc.id}`,
            text: isProposed ? "Looks good here" : "Put it here",
            onclick: () => placeProposal(loc.id),
          }),
        );
      }
      if (feedback || movable) {
        cell.addEventListener("dragenter", onDragOver);
        cell.addEventListener("dragover", onDragOver);
        cell.addEventListener("dragleave", onDragLeave);
        cell.addEventListener("drop", onDrop);
      }
      grid.append(cell);
    }
  }

  // role: "proposed" (the robot's proposal, draggable), "waiting" (the proposal while a question
  // is pending), "placed" (placed, draggable to correct it) or "fixed" (placed, not movable now).
  function chip(name, role) {
    const draggable = role === "proposed" || role === "placed";
    const classes = {
      proposed: "chip proposed-chip",
      waiting: "chip proposed-chip waiting",
      placed: "chip movable",
      fixed: "chip",
    };
    const node = el("span", {
      className: classes[role],
      "data-testid": `chip-${name}`,
      "data-object": name,
      "data-role": role,
      text: name,
    });
    if (draggable) {
      node.draggable = true;
      node.title =
        role === "proposed" ? "Drag to the place it should go" : "Drag to move it somewhere else";
      node.addEventListener("dragstart", (event) => {
        state.dragging = name;
        event.dataTransfer.effectAllowed = "move";
        event.dataTransfer.setData(DRAG_TYPE, name);
        event.dataTransfer.setData("text/plain", name);
        node.classList.add("dragging");
      });
      node.addEventListener("dragend", () => {
        state.dragging = null;
        node.classList.remove("dragging");
        for (const cell of document.querySelectorAll(".cell.drop-target")) {
          cell.classList.remove("drop-target");
        }
      });
    }
    return node;
  }

  function onDragOver(event) {
    if (!state.dragging) return;
    event.preventDefault();
    event.dataTransfer.dropEffect = "move";
    event.currentTarget.classList.add("drop-target");
  }

  function onDragLeave(event) {
    if (!event.currentTarget.contains(event.relatedTarget)) {
      event.currentTarget.classList.remove("drop-target");
    }
  }

  function onDrop(event) {
    event.preventDefault();
    const cell = event.currentTarget;
    cell.classList.remove("drop-target");
    const name = event.dataTransfer.getData(DRAG_TYPE) || state.dragging;
    state.dragging = null;
    const session = state.session;
    if (!session || !name) return;
    const target = cell.dataset.location;
    if (session.proposal && name === session.proposal.object) {
      placeProposal(target);
    } else if (session.placements && name in session.placements) {
      movePlaced(name, target);
    }
  }

  function observationsPath(session) {
    return `${API}/sessions/${encodeURIComponent(session.id)}/observations`;
  }

  // Dropping (or pressing "Put it here") on the proposed cell accepts; anywhere else corrects.
  function placeProposal(locationId) {
    const session = state.session;
    if (!canGiveFeedback(session) || state.busy) return;
    const object = session.proposal.object;
    if (locationId === session.proposal.location) {
      const said = addMessage("person", acceptText(session, object, locationId));
      act("POST", observationsPath(session), { kind: "acceptance", object }, said);
    } else {
      const said = addMessage("person", correctionText(session, object, locationId));
      act("POST", observationsPath(session), { kind: "correction", object, location: locationId }, said);
    }
  }

  // Moving an object placed earlier is a correction of that placement; dropping it back is nothing.
  function movePlaced(object, locationId) {
    const session = state.session;
    if (!canMovePlaced(session) || state.busy) return;
    if (session.placements[object] === locationId) return;
    const said = addMessage("person", `Actually, put the ${object} ${phraseOf(session, locationId)}.`);
    act("POST", observationsPath(session), { kind: "correction", object, location: locationId }, said);
  }

  function renderQueue(session) {
    const queue = $("queue");
    clear(queue);
    const placed = session.placements || {};
    const proposed = session.proposal ? session.proposal.object : null;
    const waiting = ((session.domain && session.domain.objects) || [])
      .map((obj) => obj.name)
      .filter((name) => !(name in placed) && name !== proposed);
    for (const name of waiting) {
      queue.append(
        el("li", {}, [
          el("span", { className: "chip queued", "data-testid": `queued-${name}`, text: name }),
        ]),
      );
    }
    $("pending").hidden = waiting.length === 0;
  }

  function renderProposal(session, previous) {
    const box = $("proposal");
    clear(box);
    const proposal = session.proposal;
    if (session.done) {
      box.append(el("p", { className: "done", "data-testid": "done", text: "All objects are put away." }));
    } else if (proposal) {
      box.append(
        el("p", { className: "next-object" }, [
          el("span", { className: "chip proposed-chip static", text: proposal.object }),
        ]),
        el("p", {}, [
          "Proposed place: ",
          el("strong", { "data-testid": "proposal-label", text: proposal.label || labelOf(session, proposal.location) }),
          ` (${proposal.location})`,
        ]),
      );
      const accept = el("button", {
        type: "button",
        className: "primary",
        "data-testid": "accept",
        text: "Looks good",
        onclick: () => placeProposal(proposal.location),
      });
      box.append(el("div", { className: "actions" }, [accept]));
      if (session.pending_question) {
        box.append(el("p", { className: "hint", text: "Answer the question first." }));
      }
    } else if (session.next_object) {
      box.append(
        el("p", { className: "next-object" }, [
          el("span", { className: "chip queued", text: session.next_object }),
        ]),
        el("p", { className: "hint", text: session.pending_question ? "Answer the question first." : "" }),
      );
    } else {
      box.append(el("p", { className: "hint", text: "Nothing to place." }));
    }
    // A new proposal is also said in the chat, unless a reply already said it.
    const before = previous && previous.proposal;
    const changed =
      proposal && (!before || before.object !== proposal.object || before.location !== proposal.location);
    if (changed && !session.pending_question && !lastMessageMentions(proposal.object, "proposal")) {
      addMessage("robot proposal", proposalText(session, proposal.object, proposal.location), {
        object: proposal.object,
      });
    }
  }

  function lastMessageMentions(object, kind) {
    const items = $("chat-log").children;
    const last = items[items.length - 1];
    return Boolean(last && last.dataset.kind === kind && last.dataset.object === object);
  }

  // ---- chat --------------------------------------------------------------------------------

  // Append one line to the chat log; `text` is always shown as text.
  function addMessage(kind, text, extra = {}) {
    const who = kind.split(" ")[0];
    const item = el(
      "li",
      {
        className: `msg ${kind}`,
        "data-testid": `msg-${who}`,
        "data-kind": kind.split(" ").slice(-1)[0],
        "data-object": extra.object,
        "data-question-id": extra.questionId,
      },
      [
        el("span", { className: "who", text: who === "person" ? "You" : who === "robot" ? "Robot" : "" }),
        el("span", { className: "text", text }),
      ],
    );
    const log = $("chat-log");
    log.append(item);
    log.scrollTop = log.scrollHeight;
    return item;
  }

  function addRobotMessage(message) {
    if (!message || typeof message.text !== "string") return null;
    const kind = typeof message.kind === "string" ? message.kind : "info";
    const question = message.question || null;
    const proposal = message.proposal || null;
    if (question && question.id !== undefined) state.lastQuestionId = question.id;
    return addMessage(`robot ${kind}`, message.text, {
      object: (proposal && proposal.object) || (question && question.object),
      questionId: question ? question.id : undefined,
    });
  }

  function messagesPath(session) {
    return `${API}/sessions/${encodeURIComponent(session.id)}/messages`;
  }

  // The one send control: what is typed goes as a chat message; with nothing typed, the options
  // ticked for a feature question go as the structured answer.
  async function sendText(event) {
    event.preventDefault();
    const input = $("chat-input");
    const text = input.value.trim();
    const session = state.session;
    if (!session || state.busy) return;
    if (!text) {
      const ticked = tickedFeatures();
      if (ticked === null) return;
      if (!ticked.length) {
        showStatus("Tick what mattered, or type an answer, then press Send.");
        return;
      }
      answer({ features: ticked }, `The ${ticked.join(" and the ")}.`);
      return;
    }
    const said = addMessage("person", text);
    input.value = "";
    const reply = await act("POST", messagesPath(session), { text }, said);
    // A refused message (too long, model busy, offline) goes back in the box to send again.
    if (reply === null && !input.value) input.value = text;
  }

  // The features ticked in the open feature question, or null when none is open.
  function tickedFeatures() {
    const form = document.querySelector("#quick-replies form.features");
    if (!form) return null;
    return [...form.querySelectorAll("input:checked")].map((box) => box.value);
  }

  function answer(body, said) {
    const session = state.session;
    if (!session || !session.pending_question) return;
    const bubble = addMessage("person", said);
    act("POST", `${API}/sessions/${encodeURIComponent(session.id)}/answers`, body, bubble);
  }

  // "Not sure" goes as the words a person would type, so the service reads it as it reads them.
  function notSure() {
    const session = state.session;
    if (!session || !session.pending_question) return;
    const said = addMessage("person", "Not sure.");
    act("POST", messagesPath(session), { text: "not sure" }, said);
  }

  // Quick replies for the pending question, from question.options.
  function renderQuickReplies(session) {
    const box = $("quick-replies");
    clear(box);
    const question = session.pending_question;
    const input = $("chat-input");
    input.placeholder = 'Answer, or say "looks good"';
    if (!question) {
      box.hidden = true;
      return;
    }
    box.hidden = false;
    // A question the chat has not shown yet (for example after resuming) is said now.
    if (question.id !== state.lastQuestionId) {
      state.lastQuestionId = question.id;
      addMessage("robot question", question.text, { object: question.object, questionId: question.id });
    }
    const options = question.options || {};
    if (Array.isArray(options.features)) {
      // Ticked options are sent by the composer's Send: no second send button here.
      const form = el("form", { className: "features", "data-testid": "feature-options" });
      const legend = el("legend", { text: "Tick what mattered, then press Send" });
      const fieldset = el("fieldset", {}, [legend]);
      for (const feature of options.features) {
        const id = `feature-${feature}`;
        fieldset.append(
          el("label", { className: "check", for: id }, [
            el("input", { type: "checkbox", id, value: feature, "data-testid": `option-${feature}` }),
            feature,
          ]),
        );
      }
      form.append(fieldset);
      form.append(
        el("div", { className: "actions" }, [
          el("button", {
            type: "button",
            "data-testid": "option-none",
            text: "None of them",
            onclick: () => answer({ features: [] }, "None of them."),
          }),
          el("button", {
            type: "button",
            "data-testid": "option-not-sure",
            text: "Not sure",
            onclick: notSure,
          }),
        ]),
      );
      form.addEventListener("submit", (event) => {
        event.preventDefault();
        $("composer").requestSubmit();
      });
      box.append(form);
      input.placeholder = "Tick and press Send, or type";
    } else if (Array.isArray(options.answers)) {
      const shown = { yes: "Yes", no: "No", unsure: "Not sure" };
      box.append(
        el(
          "div",
          { className: "actions" },
          options.answers.map((value) =>
            el("button", {
              type: "button",
              "data-testid": `option-${value}`,
              text: shown[value] || value,
              onclick: () => answer({ answer: value }, shown[value] || value),
            }),
          ),
        ),
      );
    } else if (options.locations && typeof options.locations === "object") {
      box.append(
        el(
          "div",
          { className: "actions" },
          Object.entries(options.locations).map(([id, label]) =>
            el("button", {
              type: "button",
              "data-testid": `option-${id}`,
              text: String(label),
              onclick: () => answer({ location: id }, String(label)),
            }),
          ),
        ),
      );
    }
  }

  // ---- belief chart ------------------------------------------------------------------------

  // One row per bar: the label on the left, the bar, the percentage on the right. Rows are built
  // once per set of labels; later updates only change widths, which the stylesheet animates.
  const CHART = { row: 28, bar: 16, top: 4, axis: 24, value: 56, gap: 10 };
  let chartKey = null;
  let lastBelief = null;

  function renderBelief(belief) {
    const chart = $("belief-chart");
    lastBelief = belief;
    if (!belief || !Array.isArray(belief.bars)) {
      clear(chart);
      chartKey = null;
      return;
    }
    const family = belief.kind === "family";
    const entropy = Number(belief.normalized_entropy);
    const shown = Number.isFinite(entropy) ? entropy.toFixed(2) : "?";
    $("belief-title").textContent =
      `Belief over ${family ? "feature subsets" : "rules"} (normalized entropy ${shown})`;
    $("belief-caption").textContent = family
      ? "Each bar is a set of features the person's rule may depend on. Entropy 1 means no idea, 0 means sure."
      : "Each bar is one rule the person may be following. Entropy 1 means no idea, 0 means sure.";
    chart.dataset.normalizedEntropy = String(belief.normalized_entropy);
    const bars = belief.bars;
    const width = Math.max(320, Math.round(chart.clientWidth || 560));
    const key = `${belief.kind}|${width}|${bars.map((bar) => String(bar.label)).join("\u0000")}`;
    if (key !== chartKey) {
      buildChart(chart, bars, width);
      chartKey = key;
    }
    const span = Number(chart.dataset.span);
    const best = Math.max(...bars.map((bar) => Number(bar.probability) || 0));
    const groups = chart.querySelectorAll("g.bar");
    bars.forEach((bar, i) => {
      const p = Math.min(1, Math.max(0, Number(bar.probability) || 0));
      const group = groups[i];
      const rect = group.querySelector("rect.bar-fill");
      rect.dataset.probability = String(bar.probability);
      rect.classList.toggle("best", p === best && p > 0);
      rect.style.width = `${(p * span).toFixed(2)}px`;
      const percent = `${(p * 100).toFixed(1)}%`;
      group.querySelector("text.bar-value").textContent = percent;
      group.querySelector("title").textContent = `${bar.label}: ${percent}`;
    });
  }

  function buildChart(chart, bars, width) {
    clear(chart);
    const height = CHART.top + bars.length * CHART.row + CHART.axis;
    chart.setAttribute("viewBox", `0 0 ${width} ${height}`);
    chart.setAttribute("width", String(width));
    chart.setAttribute("height", String(height));
    // Labels first, to measure how wide the label column must be.
    const labels = bars.map((bar, i) => {
      const text = svg("text", {
        class: "bar-label",
        x: 0,
        y: CHART.top + i * CHART.row + CHART.row / 2 + 4,
        text: String(bar.label),
      });
      chart.append(text);
      return text;
    });
    const measured = Math.max(40, ...labels.map((text) => text.getComputedTextLength()));
    const left = Math.min(Math.ceil(measured) + CHART.gap, Math.round(width * 0.45));
    const span = Math.max(60, width - left - CHART.value);
    chart.dataset.span = String(span);
    for (const tick of [0, 0.25, 0.5, 0.75, 1]) {
      const x = left + tick * span;
      chart.append(
        svg("line", { class: "grid-line", x1: x, x2: x, y1: CHART.top, y2: height - CHART.axis + 4 }),
        svg("text", { class: "tick", x, y: height - 6, "text-anchor": "middle", text: tick.toFixed(2) }),
      );
    }
    bars.forEach((bar, i) => {
      const y = CHART.top + i * CHART.row + (CHART.row - CHART.bar) / 2;
      const group = svg("g", { class: "bar", "data-label": String(bar.label) });
      group.append(
        labels[i],
        svg("rect", { class: "bar-track", x: left, y, width: span, height: CHART.bar, rx: 3 }),
        svg("rect", {
          class: "bar-fill",
          x: left,
          y,
          width: 0,
          height: CHART.bar,
          rx: 3,
          "data-testid": `belief-bar-${bar.label}`,
          "data-label": String(bar.label),
        }),
        svg("text", { class: "bar-value", x: left + span + 8, y: y + CHART.bar - 3 }),
        svg("title", { text: String(bar.label) }),
      );
      chart.append(group);
    });
    // Start every bar at zero, so the first widths animate in too.
    for (const rect of chart.querySelectorAll("rect.bar-fill")) rect.style.width = "0px";
    void chart.getBoundingClientRect();
  }

  let resizeTimer = null;
  window.addEventListener("resize", () => {
    window.clearTimeout(resizeTimer);
    resizeTimer = window.setTimeout(() => {
      if (lastBelief) renderBelief(lastBelief);
    }, 150);
  });

  // ---- controls ----------------------------------------------------------------------------

  function renderControls() {
    const session = state.session;
    const open = Boolean(session && !session.done);
    $("chat-input").disabled = !open || state.busy;
    $("chat-send").disabled = !open || state.busy;
    $("new-session").disabled = state.busy;
    for (const button of document.querySelectorAll("#proposal button, #quick-replies button, .move-here")) {
      button.disabled = state.busy || (button.closest("#proposal") && !canGiveFeedback(session));
    }
    for (const chipNode of document.querySelectorAll('.chip[data-role="proposed"], .chip[data-role="placed"]')) {
      chipNode.draggable = !state.busy;
    }
  }

  // ---- start -------------------------------------------------------------------------------

  async function init() {
    $("picker").addEventListener("submit", newSession);
    $("composer").addEventListener("submit", sendText);
    $("domain-select").addEventListener("change", showOwnDomain);
    $("own-domain-file").addEventListener("change", loadOwnDomainFile);
    await loadDomains();
    showOwnDomain();
    const id = new URL(window.location.href).searchParams.get("session");
    if (id) await resumeSession(id);
    document.body.dataset.ready = "true";
  }

  // For tests and for a robot frontend embedding the page.
  window.Clarify = { state, addMessage, addRobotMessage, applySession, renderBelief };

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
